"""Row files of an audit folder store their paths relative to the folder (CONVENTIONS 67).

In memory (``audit.json``, the reports) a path under the audit folder is written the way
``--out`` was given (``out/scenarios/a.json``). In ``rows/<id>.json`` each such path is stored
as ``./scenarios/a.json``, also inside the reproduce commands, so that a folder that is
copied or moved resumes there without rewriting: loading anchors every ``./`` token at the
folder it is read from.

Tokens are the space-separated words of every string. A token is the audit's own when it is
the folder itself or starts with the folder followed by ``/``; for ``--out .`` (where
``out / "scenarios"`` prints as ``scenarios/...``) when it starts with one of the folder's own
entries (:data:`OWN`); a name after the folder that starts with ``.`` or ``/`` (never written
by the audit) is not relocated. A foreign token that starts with ``./`` (a checkpoint given as
``./ck.json``) is stored as ``././ck.json`` (the same path) and read back as it was, so that
every stored single ``./`` token is the folder's own and a resumed audit is byte-identical.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

#: the entries an audit writes into its folder
OWN = ("scenarios/", "plans/", "plots/", "rows/", "repro-")


def _map_strings(x: Any, fn: Any) -> Any:
    if isinstance(x, str):
        return " ".join(fn(t) for t in x.split(" "))
    if isinstance(x, dict):
        return {k: _map_strings(v, fn) for k, v in x.items()}
    if isinstance(x, list):
        return [_map_strings(v, fn) for v in x]
    return x


def to_stored(result: dict[str, Any], out: Path) -> dict[str, Any]:
    """``result`` with every path under ``out`` written ``./<relative>`` (for ``rows/``)."""
    base = str(out)

    def token(t: str) -> str:
        if base == "." and t.startswith(OWN):
            return "./" + t
        rest = t[len(base) + 1 :]
        if base != "." and t.startswith(base + "/") and rest[:1] not in ("", ".", "/"):
            return "./" + rest
        return "./" + t if t.startswith("./") else t  # foreign: "././x" is the same path

    return _map_strings(result, token)  # type: ignore[no-any-return]


def from_stored(result: dict[str, Any], out: Path) -> dict[str, Any]:
    """The inverse of :func:`to_stored` for the folder ``out`` the rows are read from."""

    base = str(out)

    def token(t: str) -> str:
        if t.startswith("././"):
            return t[2:]
        if t.startswith("./"):
            return t[2:] if base == "." else f"{base}/{t[2:]}"
        return t

    return _map_strings(result, token)  # type: ignore[no-any-return]


__all__ = ["OWN", "to_stored", "from_stored"]

"""The memory limit of one planning instance: the user's choice (``--memory-limit``,
``SBOMP_MEMORY_LIMIT``) or the default.

A limit is a number of bytes with an optional binary suffix: ``K``, ``M``, ``G``, ``T``
(x 1024, 1024^2, ...; ``KiB``/``KB``/``k`` etc. read the same), e.g. ``512M``, ``1.5G``,
``2147483648``. The lattice refuses a scenario whose estimated tables exceed it
(:func:`sbomp.lattice.check_size`), naming the dominant table. The CLI option sets the
environment variable for the process, so worker processes (batch plans, datasets, audits)
inherit the same limit.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from typing import Any

#: environment variable holding the memory limit
ENV_VAR = "SBOMP_MEMORY_LIMIT"
#: the default limit [bytes]: 2 GiB, safe on the 24 GB machine with several processes
DEFAULT_MEMORY_LIMIT = 2 * 1024**3
#: the smallest limit accepted [bytes] (below it not even the default lattice fits)
MIN_MEMORY_LIMIT = 1024**2
#: the largest limit accepted [bytes] (a typo guard: 1 PiB)
MAX_MEMORY_LIMIT = 1024**5

_SUFFIX = {"": 1, "k": 1024, "m": 1024**2, "g": 1024**3, "t": 1024**4}
_PATTERN = re.compile(r"^\s*([0-9]+(?:\.[0-9]*)?|\.[0-9]+)\s*([kmgt]?)(?:i?b)?\s*$", re.IGNORECASE)


def parse_memory_limit(text: str, field: str = "--memory-limit") -> int:
    """Bytes of a limit such as ``512M`` or ``2G``; a ValueError naming ``field`` and the
    rule otherwise."""
    m = _PATTERN.match(str(text))
    if m is None:
        raise ValueError(
            f"{field}: must be a number of bytes with an optional K, M, G or T suffix "
            f"(binary: x1024), e.g. 512M or 2G; got {text!r}"
        )
    value = float(m.group(1)) * _SUFFIX[m.group(2).lower()]
    if not math.isfinite(value) or not MIN_MEMORY_LIMIT <= value <= MAX_MEMORY_LIMIT:
        raise ValueError(f"{field}: must lie between 1M and 1024T (1 MiB to 1 PiB), got {text!r}")
    return int(value)


def configured_memory_limit() -> int:
    """The limit in force: ``SBOMP_MEMORY_LIMIT`` if set (validated), else the default."""
    text = os.environ.get(ENV_VAR)
    if text is None or text.strip() == "":
        return DEFAULT_MEMORY_LIMIT
    return parse_memory_limit(text, ENV_VAR)


def resolve_memory_limit(limit: int | None) -> int:
    """``limit`` itself (a positive int), or the configured limit when None."""
    if limit is None:
        return configured_memory_limit()
    if isinstance(limit, bool) or not isinstance(limit, int) or limit <= 0:
        raise ValueError(f"memory_limit: must be a positive number of bytes, got {limit!r}")
    return limit


def _argparse_type(text: str) -> int:
    try:
        return parse_memory_limit(text, "--memory-limit")
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--memory-limit: ")) from None


def add_memory_limit_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--memory-limit`` to a command that plans (and to each of its subcommands)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if subs:
        for action in subs:
            for child in dict.fromkeys(action.choices.values()):
                add_memory_limit_option(child)
        return
    parser.add_argument(
        "--memory-limit",
        type=_argparse_type,
        default=None,
        metavar="BYTES",
        help=f"refuse lattices whose tables need more memory than this, e.g. 512M, 4G "
        f"(default: ${ENV_VAR} if set, else {DEFAULT_MEMORY_LIMIT // 1024**3}G)",
    )


def apply_memory_limit(args: Any) -> None:
    """Put a command's ``--memory-limit`` into force for this process and its workers (it
    sets ``SBOMP_MEMORY_LIMIT``); without the option, validate the variable if it is set."""
    if not hasattr(args, "memory_limit"):
        return  # a command that does not plan
    limit = args.memory_limit
    if limit is not None:
        os.environ[ENV_VAR] = str(int(limit))
    configured_memory_limit()

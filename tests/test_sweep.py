"""The sweeps on every engine (issue 31): the local pool and a real multi-process Dask cluster
(a scheduler and two single-threaded worker processes, started as `dask scheduler` and
`dask worker` subprocesses, as on a cluster of machines).

Shown here: a dataset and an audit on the cluster equal the local engine's byte for byte
(timings and the output folder's own path aside); a worker killed mid-sweep leaves the result
identical and the retries reported; an interrupted driver resumes without recomputing finished
tasks; a task failing on its input is reported and the sweep goes on.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from sbomp.cli import main
from sbomp.learning.dataset import (
    DatasetConfig,
    _worker,
    generate,
    load_manifest,
    shard_content,
    write_shard,
)
from sbomp.sweep import INPUT, OK, EngineConfig, EngineError, Sweep, Task
from verification.audit import AuditConfig, run_audit

REPO = Path(__file__).resolve().parents[1]
TINY = dict(per_shard=1, small_fraction=1.0, rows_search=200, rows_uniform=60, rows_paper=200)
N_SHARDS = 5


def _tiny(n: int = N_SHARDS, seed: int = 31) -> DatasetConfig:
    return DatasetConfig(scenarios=n, seed=seed, **TINY)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- the cluster


class Cluster:
    """`dask scheduler` + `dask worker` subprocesses (no nanny: a killed worker stays dead)."""

    def __init__(self, root: Path, workers: int = 2) -> None:
        self.root = root
        self.file = root / "scheduler.json"
        env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
        self.env = env
        log = open(root / "cluster.log", "ab")  # noqa: SIM115 (closed in stop)
        self.log = log
        self.scheduler = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "distributed.cli.dask_scheduler",
                "--scheduler-file",
                str(self.file),
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
            ],
            env=env,
            stdout=log,
            stderr=log,
        )
        _wait(lambda: self.file.exists(), "the scheduler file")
        self.address = json.loads(self.file.read_text())["address"]
        self.workers = {f"w{i}": self._worker(f"w{i}") for i in range(workers)}
        _wait(lambda: len(self.info()["workers"]) == workers, "the workers")

    def _worker(self, name: str) -> subprocess.Popen[bytes]:
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "distributed.cli.dask_worker",
                self.address,
                "--nthreads",
                "1",
                "--no-nanny",
                "--no-dashboard",
                "--name",
                name,
                "--host",
                "127.0.0.1",
            ],
            env=self.env,
            stdout=self.log,
            stderr=self.log,
        )

    def client(self) -> Any:
        from distributed import Client

        return Client(self.address, timeout=30)

    def info(self) -> dict[str, Any]:
        with self.client() as c:
            return dict(c.scheduler_info())

    def kill_busy_worker(self) -> str:
        """SIGKILL a worker that is running (or holds) a task; returns its name."""
        with self.client() as c:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                busy = {a for a, keys in c.processing().items() if keys}
                names = {a: w["name"] for a, w in c.scheduler_info()["workers"].items()}
                for addr in busy:
                    name = str(names.get(addr))
                    if name in self.workers and self.workers[name].poll() is None:
                        self.workers[name].send_signal(signal.SIGKILL)
                        self.workers[name].wait()
                        return name
                time.sleep(0.05)
        raise AssertionError("no worker became busy")

    def wait_idle(self) -> None:
        with self.client() as c:
            _wait(lambda: not any(c.processing().values()), "the workers to finish")

    def stop(self) -> None:
        for group in (list(self.workers.values()), [self.scheduler]):  # workers first
            for p in group:
                if p.poll() is None:
                    p.terminate()
            for p in group:
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        self.log.close()


def _wait(cond: Any, what: str, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    """A cluster the tests share (none of them changes it)."""
    pytest.importorskip("distributed")
    c = Cluster(tmp_path_factory.mktemp("cluster"))
    try:
        yield c
    finally:
        c.stop()


@pytest.fixture()
def own_cluster(tmp_path: Path) -> Iterator[Cluster]:
    """A cluster of the test's own (it kills a worker)."""
    pytest.importorskip("distributed")
    c = Cluster(tmp_path)
    try:
        yield c
    finally:
        c.stop()


@pytest.fixture(scope="module")
def local_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "local"
    generate(_tiny(), out, engine=EngineConfig("local", workers=1), progress=False)
    return out


def _columns(path: Path) -> dict[str, Any]:
    import h5py
    import numpy as np

    with h5py.File(path, "r") as f:
        out: dict[str, Any] = {f"nodes/{k}": np.asarray(v[()]) for k, v in f["nodes"].items()}
        for q, g in f["scenarios"].items():
            out.update({f"scenarios/{q}@{k}": g.attrs[k] for k in g.attrs})
            if "grid" in g:
                out[f"scenarios/{q}/grid"] = np.asarray(g["grid"][()])
    return out


def _shard_difference(a: Path, b: Path, name: str) -> str:
    """What differs between two shards, and which of them a fresh regeneration in this process
    reproduces (a diagnosis for a failure that cannot be rerun at will)."""
    import numpy as np

    shard = int(name.split("-")[1].split(".")[0])
    fresh = a.parent / f"fresh-{name}"
    fresh.mkdir(exist_ok=True)
    write_shard(_tiny(), fresh, shard)
    cols = {"local": _columns(a / name), "other": _columns(b / name)}
    cols["fresh"] = _columns(fresh / name)

    def _shape(v: Any) -> Any:
        return None if v is None else np.asarray(v).shape

    def same(x: Any, y: Any) -> bool:
        x, y = np.asarray(x), np.asarray(y)
        return x.shape == y.shape and bool(np.array_equal(x, y))

    lines = [f"{name}: the shards differ"]
    for key in sorted(set(cols["local"]) | set(cols["other"])):
        x, y = cols["local"].get(key), cols["other"].get(key)
        if x is None or y is None or not same(x, y):
            z = cols["fresh"].get(key)
            lines.append(
                f"  {key}: local {_shape(x)} other {_shape(y)}; a fresh run equals "
                f"local {z is not None and x is not None and same(z, x)}, "
                f"other {z is not None and y is not None and same(z, y)}"
            )
    return "\n".join(lines)


def _same_dataset(a: Path, b: Path) -> None:
    """Every shard's content byte for byte (every array's dtype, shape and bytes, every
    attribute; not the HDF5 container, which may carry uninitialised bytes from the library:
    CONVENTIONS 41); the manifests equal but for the runs (engine, cost)."""
    shards = sorted(p.name for p in a.glob("shard-*.h5"))
    assert shards == sorted(p.name for p in b.glob("shard-*.h5")) and len(shards) == N_SHARDS
    for name in shards:
        if shard_content(a / name) != shard_content(b / name):
            raise AssertionError(_shard_difference(a, b, name))
    ma, mb = load_manifest(a), load_manifest(b)
    ma.pop("runs"), mb.pop("runs")
    assert ma == mb and ma["complete"] and not ma["failures"]


# ------------------------------------------------------------------------------- datasets


@pytest.mark.distributed
def test_dataset_on_the_cluster_equals_the_local_one(
    cluster: Cluster, local_dataset: Path, tmp_path: Path
) -> None:
    out = tmp_path / "dask"
    eng = EngineConfig("dask", address=cluster.address)
    m = generate(_tiny(), out, engine=eng, progress=False)
    _same_dataset(local_dataset, out)
    run = m["runs"][-1]
    assert run["engine"] == "dask" and run["address"] == cluster.address
    assert run["tasks"] == run["done"] == N_SHARDS and run["workers"] == 2
    assert run["retries"] == 0 and run["failures"] == [] and run["cpu_seconds"] > 0
    assert run["versions"]["sbomp"] and m["seeds"] == [_tiny().scenario_seed(n) for n in range(5)]


@pytest.mark.distributed
def test_a_worker_killed_mid_sweep_changes_nothing_but_the_retries(
    own_cluster: Cluster, local_dataset: Path, tmp_path: Path
) -> None:
    cluster = own_cluster
    out = tmp_path / "killed"
    killed: list[str] = []

    def on_shard(_entry: dict[str, Any]) -> None:
        if not killed:
            killed.append(cluster.kill_busy_worker())

    m = generate(
        _tiny(),
        out,
        engine=EngineConfig("dask", address=cluster.address),
        progress=False,
        on_shard=on_shard,
    )
    assert killed and len(cluster.info()["workers"]) == 1
    _same_dataset(local_dataset, out)
    run = m["runs"][-1]
    assert run["retries"] >= 1 and run["done"] == N_SHARDS and run["failures"] == []


@pytest.mark.distributed
def test_an_interrupted_driver_resumes_without_recomputing(
    cluster: Cluster, local_dataset: Path, tmp_path: Path
) -> None:
    out = tmp_path / "resumed"
    eng = EngineConfig("dask", address=cluster.address)
    seen: list[int] = []

    def interrupt(entry: dict[str, Any]) -> None:
        seen.append(entry["shard"])
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        generate(_tiny(), out, engine=eng, progress=False, on_shard=interrupt)
    cluster.wait_idle()  # tasks already running when the driver left may still write
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("shard-*.h5")}
    assert 2 <= len(before) < N_SHARDS or len(before) == N_SHARDS
    m = generate(_tiny(), out, engine=eng, progress=False)
    run = m["runs"][-1]
    assert run["reused"] == len(before) and run["tasks"] == N_SHARDS - len(before)
    assert {p: (out / p).stat().st_mtime_ns for p in before} == before  # not rewritten
    _same_dataset(local_dataset, out)
    assert [r["engine"] for r in m["runs"]] == ["dask", "dask"]


# --------------------------------------------------------------------------------- audits


def _audit_files(out: Path) -> dict[str, Any]:
    """Every file the audit wrote per scenario, timings dropped, the folder's path masked."""

    def clean(x: Any) -> Any:
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items() if "seconds" not in k}
        if isinstance(x, list):
            return [clean(v) for v in x]
        if isinstance(x, str):
            return x.replace(str(out), "OUT")
        return x

    files = {}
    for p in sorted(out.rglob("*.json")):
        if p.parent == out:  # audit.json: checked through the rows it assembles
            continue
        files[str(p.relative_to(out))] = clean(json.loads(p.read_text()))
    return files


AUDIT = dict(
    suite="random:3:31",
    heuristics=("dp", "st", "weighted"),
    epsilons=(1.5,),
    anchors=("dp",),
    plots=False,
    max_seconds=20.0,
)


@pytest.mark.distributed
def test_audit_on_the_cluster_equals_the_local_one(cluster: Cluster, tmp_path: Path) -> None:
    cfg = AuditConfig(jobs=1, **AUDIT)  # type: ignore[arg-type]
    local = run_audit(cfg, tmp_path / "local", progress=None)
    eng = EngineConfig("dask", address=cluster.address)
    dist = run_audit(cfg, tmp_path / "dask", progress=None, engine=eng)
    assert _audit_files(tmp_path / "local") == _audit_files(tmp_path / "dask")
    assert len(_audit_files(tmp_path / "dask")) >= 3 * 4  # rows, scenario and plan files
    assert dist["summary"]["ok"] == local["summary"]["ok"]
    assert dist["config"]["engine"] == "dask" and dist["config"]["jobs"] == 2
    sweep = dist["summary"]["sweep"]
    assert sweep["tasks"] == sweep["done"] == 3 and sweep["failures"] == []
    again = run_audit(cfg, tmp_path / "dask", progress=None, engine=eng)
    assert again["summary"]["reused_scenarios"] == 3 and again["summary"]["sweep"]["tasks"] == 0


# ------------------------------------------------------------------------ failing inputs


def _bad_shard_tasks(tmp_path: Path) -> list[Task]:
    good = _tiny(2).to_dict()
    bad = dict(good, mode="nonsense")  # DatasetError: mode
    return [
        Task("good", (good, str(tmp_path), 0)),
        Task("bad", (bad, str(tmp_path), 1)),
        Task("good-too", (good, str(tmp_path), 1)),
    ]


def _check_failing_input(eng: EngineConfig, tmp_path: Path) -> None:
    with Sweep(eng, total=3, label="shards") as sw:
        sw.check_shared(tmp_path)
        outs = {o.key: o for o in sw.run(_worker, _bad_shard_tasks(tmp_path))}
    assert outs["good"].kind == outs["good-too"].kind == OK
    assert outs["bad"].kind == INPUT and "mode" in str(outs["bad"].error)
    assert "DatasetError" in str(outs["bad"].traceback)
    r = sw.report
    assert (r.tasks, r.done, r.retries, len(r.failures)) == (3, 2, 0, 1)
    assert r.failures[0]["key"] == "bad" and r.cpu_seconds > 0


def test_a_failing_input_is_reported_and_the_local_sweep_goes_on(tmp_path: Path) -> None:
    _check_failing_input(EngineConfig("local", workers=2), tmp_path)


@pytest.mark.distributed
def test_a_failing_input_is_reported_and_the_cluster_sweep_goes_on(
    cluster: Cluster, tmp_path: Path
) -> None:
    _check_failing_input(EngineConfig("dask", address=cluster.address), tmp_path)


def test_engine_options_are_checked(tmp_path: Path) -> None:
    with pytest.raises(EngineError, match="--address"):
        EngineConfig("local", address="tcp://127.0.0.1:8786")
    with pytest.raises(EngineError, match="--engine"):
        EngineConfig("spark")
    out = str(tmp_path / "d")
    assert main(["dataset", "generate", "--out", out, "--address", "tcp://x:1"]) == 2
    with pytest.raises(ValueError, match="unique"):
        with Sweep(EngineConfig(), total=2) as sw:
            list(sw.run(_worker, [Task("a", None), Task("a", None)]))


def test_cli_dataset_on_a_local_dask_cluster(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("distributed")
    out = tmp_path / "cli"
    args = ["dataset", "generate", "--out", str(out), "--scenarios", str(N_SHARDS), "--quiet"]
    args += ["--seed", "31", "--per-shard", "1", "--engine", "dask", "--workers", "2"]
    assert main([*args, "--small-fraction", "1.0"]) == 0
    text = capsys.readouterr().out
    assert "sweep on dask (2 workers): 5 tasks, 0 reused, 5 run, 0 retries, 0 failures" in text
    m = load_manifest(out)
    assert m["complete"] and m["runs"][-1]["engine"] == "dask"


# ------------------------------------------------------------------- streamed training


def _rep(data: Path) -> Any:
    from sbomp.learning.representation import RepresentationConfig

    return RepresentationConfig.from_dict(load_manifest(data)["config"]["representation"])


def _val_scen(data: Path, val_fraction: float = 0.4) -> Any:
    import numpy as np

    n = load_manifest(data)["counts"]["scenarios"]
    return np.random.default_rng(0).permutation(n)[: int(round(val_fraction * n))]


def test_the_feature_cache_holds_the_in_memory_rows(local_dataset: Path) -> None:
    import numpy as np

    from sbomp.learning.stream import build_cache
    from sbomp.learning.train import FEATURE_KEYS, load_features

    rep = _rep(local_dataset)
    mem = load_features(local_dataset, rep)
    cache = build_cache(local_dataset, rep, 3.0)
    again = build_cache(local_dataset, rep, 3.0)  # reused, not rebuilt
    assert [s.path.stat().st_mtime_ns for s in again["dp"]] == [
        s.path.stat().st_mtime_ns for s in cache["dp"]
    ]
    for a in ("dp", "st"):
        assert len(cache[a]) == N_SHARDS
        parts = [s.load() for s in cache[a]]
        for k in FEATURE_KEYS:
            assert np.array_equal(np.concatenate([p[k] for p in parts]), mem[a][k]), (a, k)
        assert sum(s.certified for s in cache[a]) == int(mem[a]["certified"][0])


def test_the_stream_yields_every_training_row_once_per_epoch(local_dataset: Path) -> None:
    import numpy as np

    from sbomp.learning.stream import _split, build_cache, normalisation, shard_batches

    shards = build_cache(local_dataset, _rep(local_dataset), 3.0)["dp"]
    val = _val_scen(local_dataset)
    train_x = np.concatenate([s.load()["X"][_split(s.load(), val)[0]] for s in shards])
    sizes = sorted((len(_split(s.load(), val)[0]) for s in shards), reverse=True)
    stream = shard_batches(shards, val, batch_size=64, window=2, seed=5)

    def epoch(e: int) -> Any:
        stream.epoch = e
        return np.concatenate([x.numpy() for x, _y, _d, _c in stream])

    e1, e1_again, e2 = epoch(1), epoch(1), epoch(2)
    assert np.array_equal(e1, e1_again) and not np.array_equal(e1, e2)
    for got in (e1, e2):  # the same rows, each once
        assert np.array_equal(np.unique(got, axis=0), np.unique(train_x, axis=0))
        assert len(got) == len(train_x)
    assert stream.max_rows_held <= sizes[0] + sizes[1]  # two shards at a time
    mean, std, n = normalisation(shards, val)
    assert n == len(train_x)
    np.testing.assert_allclose(mean, train_x.astype(np.float64).mean(0), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(std, train_x.astype(np.float64).std(0, ddof=1), rtol=1e-9, atol=1e-9)


def test_streamed_training_is_deterministic_and_sees_the_same_rows(
    local_dataset: Path, tmp_path: Path
) -> None:
    from sbomp.learning.heuristic import load_checkpoint
    from sbomp.learning.train import TrainConfig, train

    cfg = TrainConfig(epochs=2, patience=2, val_fraction=0.4)
    mem = train(local_dataset, tmp_path / "mem.pt", cfg, progress=False)
    a = train(local_dataset, tmp_path / "a.pt", cfg, progress=False, stream=True, window=2)
    b = train(local_dataset, tmp_path / "b.pt", cfg, progress=False, stream=True, window=2)
    ja, jb = (json.loads(Path(r["json"]).read_text()) for r in (a, b))
    assert ja["weights"] == jb["weights"] and ja["train"]["stream_window_shards"] == 2
    jm = json.loads(Path(mem["json"]).read_text())
    assert "stream_window_shards" not in jm["train"]
    for anchor in ("dp", "st"):
        for k in ("rows_train", "rows_val", "rows_certified"):
            assert a["metrics"][anchor][k] == mem["metrics"][anchor][k], (anchor, k)
        assert a["metrics"][anchor]["streamed"]["window_shards"] == 2
    load_checkpoint(str(tmp_path / "a.json"))  # the planner reads it


def test_a_worker_without_the_output_folder_or_with_other_sources_is_refused(
    tmp_path: Path,
) -> None:
    from sbomp.sweep import Engine, versions

    class Remote(Engine):
        def __init__(self, view: dict[str, Any]) -> None:
            self.view = view

        def worker_view(self, probe: Path) -> dict[str, dict[str, Any]]:
            assert probe.exists()  # the driver wrote it
            return self.view

    mine = versions()
    cases = [
        ({"tcp://b:1": {"sees": False, "versions": mine}}, "--out: .* not visible"),
        (
            {"tcp://b:1": {"sees": True, "versions": dict(mine, sbomp_sources="0" * 16)}},
            "--engine: worker tcp://b:1 runs other versions .*sbomp_sources",
        ),
    ]
    for view, message in cases:
        sw = Sweep(EngineConfig(), total=1)
        sw._engine = Remote(view)
        with pytest.raises(EngineError, match=message):
            sw.check_shared(tmp_path)
        assert not list(tmp_path.glob(".sweep-probe-*"))  # the probe is removed
    sw = Sweep(EngineConfig(), total=1)
    sw._engine = Remote({"tcp://b:1": {"sees": True, "versions": mine}})
    sw.check_shared(tmp_path)


# ----------------------------------------------------------------------------- references


def _reference_content(out: Path) -> dict[str, Any]:
    def clean(x: Any) -> Any:
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items() if "seconds" not in k}
        if isinstance(x, list):
            return [clean(v) for v in x]
        return x

    return {p.name: clean(json.loads(p.read_text())) for p in sorted(out.glob("*.reference.json"))}


def _references(out: Path, eng: EngineConfig | None = None) -> tuple[int, str]:
    import io

    from ocp_reference.cli import ReferenceConfig, run_reference

    text = io.StringIO()
    config = ReferenceConfig(scenario="builtin:receding_vehicle")
    code = run_reference(config, out_dir=str(out), stream=text, engine=eng)
    return code, text.getvalue()


@pytest.mark.distributed
def test_references_on_the_cluster_equal_the_local_ones_and_resume(
    cluster: Cluster, tmp_path: Path
) -> None:
    code, _ = _references(tmp_path / "local")
    assert code == 0
    eng = EngineConfig("dask", address=cluster.address)
    code, text = _references(tmp_path / "dask", eng)
    assert code == 0 and "sweep on dask" in text and "1 run" in text
    assert _reference_content(tmp_path / "local") == _reference_content(tmp_path / "dask")
    f = tmp_path / "dask" / "receding_vehicle.reference.json"
    before = f.stat().st_mtime_ns
    code, text = _references(tmp_path / "dask", eng)
    assert code == 0 and f.stat().st_mtime_ns == before and "1 reused, 0 run" in text
    m = json.loads((tmp_path / "dask" / "reference-manifest.json").read_text())
    assert m["scenarios"][0]["key"] == json.loads(f.read_text())["key"]
    assert m["run"]["engine"] == "dask" and m["failures"] == []

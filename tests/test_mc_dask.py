"""apfd-mc on real Dask (slow: worker processes): the same rows, bit for bit, in process,
on a 2-worker LocalCluster, resumed halfway, after Ctrl-C, after a worker is killed, and on
a real `dask scheduler` + `dask worker` pair on loopback; an unreachable scheduler exits 2
with its address. Encounters are short pairs (seconds each); every process started here is
killed at the end, also on failure."""

import copy
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from apfd.config import read_yaml
from apfd.mc import cli, store
from apfd.sim import children

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
DASK = Path(sys.executable).parent / "dask"
N = 6
SEED = 3


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    raw = copy.deepcopy(read_yaml(REPO / "configs/mc/default.yaml"))
    raw["vehicle_count"] = {2: 1.0}
    raw["geometry"]["time_to_cpa_s"] = [18, 19]
    p = tmp_path_factory.mktemp("model") / "short.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


def mc(model_path, out, *extra, n=N):
    return cli.main([str(model_path), "--encounters", str(n), "--seed", str(SEED), "--quiet", "--out", str(out),
                     *extra])


@pytest.fixture(scope="module")
def serial_rows(model_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    assert mc(model_path, out, "--workers", "0") == 0
    rows = store.canonical_rows(out / store.RESULTS)
    assert len(rows) == 3 * N
    return rows


def test_local_cluster_and_resume_give_the_serial_rows(model_path, serial_rows, tmp_path):
    assert mc(model_path, tmp_path / "k2", "--workers", "2", "--batch", "1") == 0
    assert store.canonical_rows(tmp_path / "k2" / store.RESULTS) == serial_rows
    assert mc(model_path, tmp_path / "one", "--workers", "1", n=N // 2) == 0
    assert mc(model_path, tmp_path / "one", "--workers", "2", "--resume") == 0
    assert store.canonical_rows(tmp_path / "one" / store.RESULTS) == serial_rows
    runs = store.read_run_records(tmp_path / "one")
    assert [r["status"] for r in runs] == ["complete", "complete"]
    assert [r["to_fly"] for r in runs] == [N // 2, N - N // 2]


def _apfd_mc(model_path, out, *extra, n=N):
    # Started as from a terminal, Ctrl-C at its default also where the suite runs with it ignored
    # (a background job, `make test &`): an ignored signal stays ignored in a child, a handled one not.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return children.popen([sys.executable, "-m", "apfd.mc.cli", str(model_path), "--encounters", str(n), "--seed",
                               str(SEED), "--out", str(out), "--quiet", *extra], cwd=REPO, start_new_session=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    finally:
        signal.signal(signal.SIGINT, previous)


def _wait_rows(path: Path, proc, at_least: int, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and path.read_text().count("\n") >= at_least:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    raise AssertionError(f"no {at_least} rows in {path} within {timeout_s} s")


def _group_alive(pgid: int) -> list[int]:
    alive = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == pgid and fields[0] != "Z":
                alive.append(int(d.name))
    return alive


def _kill_group(proc) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=10)


def test_ctrl_c_stops_the_workers_and_leaves_a_resumable_file(model_path, serial_rows, tmp_path):
    out = tmp_path / "int"
    # Ten times the serial run's encounters: N of them finish in well under the 0.2 s between two
    # looks at the file, so the interrupt would come after the end (exit 0, nothing to resume).
    many = 10 * N
    proc = _apfd_mc(model_path, out, "--workers", "2", "--batch", "1", n=many)
    try:
        _wait_rows(out / store.RESULTS, proc, 3)
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 130, err
        assert "--resume" in err and "Traceback" not in err
        deadline = time.monotonic() + 20
        while _group_alive(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _group_alive(proc.pid), "worker processes outlived apfd-mc"
    finally:
        _kill_group(proc)
    assert store.read_run_records(out)[-1]["status"] == "interrupted"
    assert mc(model_path, out, "--workers", "0", "--resume", n=many) == 0
    rows = store.canonical_rows(out / store.RESULTS)
    assert len(rows) == 3 * many
    assert [r for r in rows if json.loads(r)["i"] < N] == serial_rows


def _worker_pids(parent: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
                cmd = (d / "cmdline").read_bytes()
            except OSError:
                continue
            if ppid == parent and b"spawn_main" in cmd:
                out.append(int(d.name))
    return out


def test_a_killed_worker_loses_only_its_batch(model_path, serial_rows, tmp_path):
    out = tmp_path / "kill"
    proc = _apfd_mc(model_path, out, "--workers", "2", "--batch", "1")
    try:
        _wait_rows(out / store.RESULTS, proc, 3)
        victims = _worker_pids(proc.pid)
        assert victims, "no worker processes found"
        os.kill(victims[0], signal.SIGKILL)  # mid-batch: the nanny restarts it, the scheduler retries
        _, err = proc.communicate(timeout=240)
        assert proc.returncode == 0, err
    finally:
        _kill_group(proc)
    assert store.canonical_rows(out / store.RESULTS) == serial_rows


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_real_scheduler_and_worker_on_loopback(model_path, serial_rows, tmp_path):
    port = _free_tcp_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = []
    try:
        procs.append(children.popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                     "--no-dashboard"], start_new_session=True, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL, cwd=tmp_path))
        procs.append(children.popen([str(DASK), "worker", address, "--nworkers", "1", "--nthreads", "1",
                                     "--host", "127.0.0.1", "--no-dashboard"], start_new_session=True,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path))
        assert mc(model_path, tmp_path / "remote", "--scheduler", address) == 0
        assert store.canonical_rows(tmp_path / "remote" / store.RESULTS) == serial_rows
        assert store.read_run_records(tmp_path / "remote")[-1]["scheduler"] == address
    finally:
        for p in reversed(procs):
            _kill_group(p)


def test_unreachable_scheduler_exits_2_naming_it(model_path, tmp_path):
    address = f"tcp://127.0.0.1:{_free_tcp_port()}"  # nobody listens there
    proc = subprocess.run([sys.executable, "-m", "apfd.mc.cli", str(model_path), "--encounters", "2",
                           "--scheduler", address, "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=30, cwd=REPO)
    assert proc.returncode == 2
    assert address in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_bench_mc_part_quick(tmp_path):
    proc = subprocess.run([sys.executable, str(REPO / "tools/bench"), "--quick", "--only", "mc", "--out",
                           str(tmp_path)], capture_output=True, text=True, timeout=240, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    import json
    part = json.loads((tmp_path / "bench.json").read_text())["parts"]["mc"]
    assert part["serial"]["runs_per_core_s"] > 0
    assert [d["workers"] for d in part["dask"]] == [1, 2]
    assert "Monte Carlo throughput" in (tmp_path / "performance.md").read_text()

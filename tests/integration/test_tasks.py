"""Runs as Dask tasks (hil.apps.tasks): a real local cluster, a real ``dask scheduler``
with ``dask worker`` processes, real two-process runs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import cloudpickle
import pytest

from hil.apps.campaign.runner import cyclic_started
from hil.apps.study import run_matrix
from hil.apps.tasks import Executor, SchedulerError, Task, launch_run

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
# the task functions below travel by value: workers need not import this test module
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def _wait_for(cond: object, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {timeout} s")
        time.sleep(0.05)  # polling a condition with a deadline


def _run_processes(run_dir: Path) -> list[int]:
    """Live processes whose command line names ``run_dir`` (the runs' children)."""
    pids = []
    for d in os.listdir("/proc"):
        if d.isdigit() and int(d) != os.getpid():
            try:
                cmd = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ")
            except OSError:
                continue
            if str(run_dir).encode() in cmd and b"pytest" not in cmd:
                pids.append(int(d))
    return pids


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[str]:
    """A real ``dask scheduler`` and two ``dask worker`` processes on loopback."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    sf = tmp_path / "scheduler.json"
    py = sys.executable
    procs = [
        subprocess.Popen(
            [
                py,
                "-m",
                "distributed.cli.dask_scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(sf),
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    ]  # fmt: skip
    try:
        _wait_for(sf.exists, 60, "scheduler file")
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [
                        py,
                        "-m",
                        "distributed.cli.dask_worker",
                        "--scheduler-file",
                        str(sf),
                        "--nthreads",
                        "1",
                        "--no-dashboard",
                        "--host",
                        "127.0.0.1",
                    ],
                    env=env,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )  # fmt: skip
        import json

        _wait_for(lambda: "address" in json.loads(sf.read_text() or "{}"), 30, "address")
        addr = json.loads(sf.read_text())["address"]
        from distributed import Client

        with Client(addr, timeout="60s") as c:  # both workers up before the test begins
            c.wait_for_workers(2, timeout=120)
        yield addr
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_local_cluster_and_remote_scheduler_give_equal_results(
    dask_cluster: str, tmp_path: Path
) -> None:
    args = ("mistral", ["mistral_payload_480"], ["afbsmc", "ffpd"], 0.2)
    local = run_matrix(*args, tmp_path / "local", workers=2, seed=4, progress=False)
    with Executor(dask_cluster) as ex:
        remote = run_matrix(*args, tmp_path / "remote", seed=4, progress=False, executor=ex)
        assert len(ex.client.scheduler_info(n_workers=-1)["workers"]) == 2

    def strip(rows: list) -> list:  # type: ignore[type-arg]
        return [{k: v for k, v in vars(r).items() if k not in ("wall_s", "note")} for r in rows]

    assert [r.status for r in local] == [0, 0], [r.note for r in local]
    assert [r.cycles for r in remote] == [401, 401]
    assert strip(local) == strip(remote)


def test_a_task_whose_worker_is_killed_mid_run_is_retried_elsewhere(tmp_path: Path) -> None:
    run_dir = tmp_path / "victim"
    task = Task(
        "victim", launch_run, ({"robot": "demo2", "duration": 8.0, "seed": 1}, run_dir), run_dir
    )
    killed: list[int] = []
    with Executor(workers=2) as ex:

        def kill_its_worker() -> None:
            _wait_for(lambda: ex.client is not None and cyclic_started(run_dir), 120, "cyclic")
            busy = [w for w, keys in ex.client.processing().items() if keys]
            assert len(busy) == 1, busy
            pid = ex.client.run(os.getpid, workers=busy)[busy[0]]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

        t = threading.Thread(target=kill_its_worker, daemon=True)
        t.start()
        (rep,) = list(ex.run([task]))
        t.join(5)
    assert killed, "the worker was never killed"
    assert rep.attempts == 2 and rep.retried and "ran 2 times" in rep.retry_note()
    assert rep.ok and rep.value is not None, rep.error
    assert rep.value.status == 0 and rep.value.cycles == 16000 and rep.value.lost == 0
    assert not _run_processes(run_dir)  # the first attempt's children went with their worker


def test_the_time_limit_kills_a_run_that_does_not_finish(tmp_path: Path) -> None:
    run_dir = tmp_path / "long"
    task = Task("long", launch_run, ({"robot": "mistral", "duration": 600.0}, run_dir), run_dir)
    with Executor(workers=1, time_limit=10.0) as ex:
        (rep,) = list(ex.run([task]))
    assert rep.timed_out and rep.value is None
    assert "time limit of 10.0 s" in rep.error
    assert not _run_processes(run_dir)


def _hang(run_dir: Path, timeout: float | None = None) -> str:
    """A task that ignores its time limit: its child ignores SIGTERM and never ends."""
    code = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(600)"
    child = subprocess.Popen([sys.executable, "-c", code, str(run_dir)])
    child.wait()
    return f"child ended with {child.returncode}"


def test_the_watchdog_kills_a_hanging_task_past_its_time_limit(tmp_path: Path) -> None:
    run_dir = tmp_path / "hang"
    with Executor(workers=1, time_limit=2.0, hard_grace=1.0) as ex:
        (rep,) = list(ex.run([Task("hang", _hang, (run_dir,), run_dir)]))
    assert rep.timed_out and rep.value is None and "watchdog" in rep.error
    assert not _run_processes(run_dir)


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["study", "--scheduler", "tcp://127.0.0.1:1"], "no scheduler answered"),
        (["study", "--scheduler", "127.0.0.1:8786"], "expected tcp://HOST:PORT"),
        (["faults", "run", "--scheduler", "tcp://127.0.0.1:1"], "no scheduler answered"),
        (["lpe", "--trajectory", "1", "--scheduler", "tcp://no such host:1"], "expected tcp://"),
        (["run", "--iface", "10.254.254.254"], "an address of this host"),
        (["run", "--iface", "nosuch9"], "an interface with an IPv4 address"),
        (["run", "--telemetry-endpoint", "udp/1.2.3.4:7447"], "tcp/HOST:PORT"),
        (["run", "--bus", "udp_multicast:239.1.2.3:5000:ttl=3"], "iface=ADDR"),
    ],
)
def test_bad_addresses_and_unreachable_schedulers_exit_2_naming_them(
    argv: list[str], says: str, tmp_path: Path
) -> None:
    p = subprocess.run(
        [sys.executable, "-m", "hil.apps.cli", *argv, "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,  # a bound, not a measurement: the connect timeout is 5 s
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    assert p.returncode == 2, p.stderr[-2000:]
    assert says in p.stderr, p.stderr[-2000:]


def test_a_scheduler_without_workers_is_refused(tmp_path: Path) -> None:
    sf = tmp_path / "s.json"
    sched = subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
         "--port", "0", "--no-dashboard", "--scheduler-file", str(sf)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        import json

        _wait_for(lambda: sf.exists() and "address" in sf.read_text(), 60, "scheduler file")
        addr = json.loads(sf.read_text())["address"]
        ex = Executor(addr)
        with pytest.raises(SchedulerError, match="has no worker"):
            list(ex.run([Task("x", launch_run, ({}, tmp_path / "x"), tmp_path / "x")]))
        ex.close()
    finally:
        sched.terminate()
        sched.wait(20)

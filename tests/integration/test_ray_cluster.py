"""``infogather sweep --backend ray --address``: a real cluster from ``ray start``, on this machine.

The recipe of docs/REPRODUCTION.md ("Scale-out on a Ray cluster") on loopback: a head node
(``ray start --head --port=P``) and a second node joining it (``ray start --address=127.0.0.1:P``),
one CPU each; the sweep reaches them through ``--address``, resumes through it, and gives the
local backend's summary byte for byte. Every process the cluster started is stopped by pid in a
``finally`` block (never ``ray stop``, which would stop every Ray instance on the machine).

Opt-in (``INFOGATHER_TEST_RAY_CLUSTER=1``): it starts a two-node cluster and interrupts a sweep
midway, which needs the machine to itself — on a loaded 2-core machine the sweep can finish before
the interrupt lands, and the test then fails for want of an interruption.
"""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(os.environ.get("INFOGATHER_TEST_RAY_CLUSTER") != "1",
                       reason="starts a Ray cluster: set INFOGATHER_TEST_RAY_CLUSTER=1"),
]

RAY = Path(sys.executable).with_name("ray")
ENV = dict(os.environ, SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg", RAY_USAGE_STATS_ENABLED="0",
           PYTHONUNBUFFERED="1",  # a SIGKILLed sweep has printed what it printed
           PYTHONPATH=str(Path(__file__).resolve().parents[2]))
CLI = [sys.executable, "-m", "infogather_env.cli"]
SWEEP = ["sweep", "indoor", "--grid", "n_robots=1,2", "--steps", "3",
         "--set", "n_state_samples=16", "--set", "n_obs_samples=16"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cluster_processes(psutil, roots, temp_dir: str, port: int) -> set:
    """``ray start``'s processes and every process of this cluster, with their descendants.

    A daemon of the cluster names its temporary directory or its GCS port on its command line.
    """
    found = set()
    for p in psutil.process_iter(["cmdline"]):
        cmd = " ".join(p.info["cmdline"] or [])
        if temp_dir in cmd or f":{port} " in cmd + " " or f"--port={port}" in cmd:
            found.add(p)
    for root in list(roots) + list(found):
        try:
            found.add(root)
            found.update(root.children(recursive=True))
        except psutil.NoSuchProcess:
            pass
    return {p for p in found if p.pid != os.getpid()}


def _stop(psutil, procs: set) -> list:
    """SIGTERM, then SIGKILL after 15 s; the processes still running afterwards."""
    def running(p):
        try:
            return p.status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False

    for sig, wait in ((signal.SIGTERM, 15.0), (signal.SIGKILL, 5.0)):
        for p in procs:
            if running(p):
                try:
                    p.send_signal(sig)
                except psutil.NoSuchProcess:
                    pass
        deadline = time.monotonic() + wait
        while any(running(p) for p in procs) and time.monotonic() < deadline:
            time.sleep(0.2)
    return [p for p in procs if running(p)]


def _ray_start(args, log: Path) -> "subprocess.Popen":
    """``ray start ARGS --block``: its daemons stay its descendants until it is stopped."""
    return subprocess.Popen([str(RAY), "start", *args, "--disable-usage-stats", "--block"],
                            env=ENV, stdout=log.open("w"), stderr=subprocess.STDOUT,
                            start_new_session=True)


def _wait_for_nodes(address: str, n: int, timeout: float = 120.0) -> list[dict]:
    """The cluster's alive nodes, once there are ``n`` of them (a separate driver process)."""
    code = ("import json, ray; ray.init(address=%r, logging_level='ERROR', log_to_driver=False); "
            "print(json.dumps([{'cpus': x['Resources'].get('CPU'), 'alive': x['Alive']} "
            "for x in ray.nodes() if x['Alive']]))")
    deadline = time.monotonic() + timeout
    while True:
        out = subprocess.run([sys.executable, "-c", code % address], env=ENV, capture_output=True,
                             text=True, timeout=timeout)
        if out.returncode == 0:
            nodes = json.loads(out.stdout.strip().splitlines()[-1])
            if len(nodes) >= n:
                return nodes
        if time.monotonic() > deadline:
            raise AssertionError(f"no {n}-node cluster at {address}: {out.stdout}{out.stderr}")
        time.sleep(1.0)


def _driver_pids(address: str) -> set[int]:
    """The process ids of every driver the cluster's GCS has recorded (its job table)."""
    code = ("import json, ray; ray.init(address=%r, logging_level='ERROR', log_to_driver=False); "
            "from ray._private.state import state; "
            "print(json.dumps([j['DriverPid'] for j in state.job_table()]))")
    out = subprocess.run([sys.executable, "-c", code % address], env=ENV, capture_output=True,
                         text=True, timeout=120, check=True)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def _wait_until_idle(address: str, cpus: float, timeout: float = 60.0) -> None:
    """Wait until the cluster has ``cpus`` CPUs free (no task of an earlier driver running)."""
    code = ("import ray, time; ray.init(address=%r, logging_level='ERROR', log_to_driver=False); "
            "t = time.monotonic() + %r\n"
            "while ray.available_resources().get('CPU', 0) < %r and time.monotonic() < t:\n"
            "    time.sleep(0.5)\n"
            "print(ray.available_resources().get('CPU', 0))")
    out = subprocess.run([sys.executable, "-c", code % (address, timeout, cpus)], env=ENV,
                         capture_output=True, text=True, timeout=timeout + 60, check=True)
    assert float(out.stdout.strip().splitlines()[-1]) == cpus, "tasks still run on the cluster"


def _sweep(args, out: Path) -> tuple[int, str]:
    """Run ``infogather sweep`` in its own process; ``(its pid, its stdout)``."""
    proc = subprocess.Popen([*CLI, *SWEEP, *args, "--out", str(out)], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr[-3000:]
    return proc.pid, stdout


def test_sweep_on_a_ray_start_cluster_resumes_and_matches_local(tmp_path):
    pytest.importorskip("ray")
    psutil = pytest.importorskip("psutil")
    if not RAY.exists():
        pytest.skip("no ray executable next to this Python")
    # a short path: Ray's unix sockets live under it (at most 107 characters)
    temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")
    port = _free_port()
    address = f"127.0.0.1:{port}"
    roots = []
    try:
        roots.append(_ray_start(["--head", f"--port={port}", "--num-cpus=1",
                                 "--include-dashboard=false", f"--temp-dir={temp_dir}"],
                                tmp_path / "head.log"))
        _wait_for_nodes(address, 1)
        roots.append(_ray_start([f"--address={address}", "--num-cpus=1"], tmp_path / "node.log"))
        nodes = _wait_for_nodes(address, 2)
        assert [n["cpus"] for n in nodes] == [1.0, 1.0]

        cluster = tmp_path / "cluster"
        first, _ = _sweep(["--runs", "2", "--backend", "ray", "--address", address], cluster)
        # a larger sweep shares seeds 0, 1 of both cells with the first: it reuses those 4 files;
        # interrupted once some of its own runs are stored, by SIGINT (Ctrl-C), then by SIGKILL
        big = [*CLI, *SWEEP, "--runs", "100", "--backend", "ray", "--address", address,
               "--out", str(cluster)]
        drivers, kept = [], 4
        for sig, rc in ((signal.SIGINT, 130), (signal.SIGKILL, -signal.SIGKILL)):
            proc = subprocess.Popen(big, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True,  # SIGINT as a foreground job has it (not ignored)
                                    preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
            drivers.append(proc.pid)
            deadline = time.monotonic() + 120
            while (len(list((cluster / "runs").glob("*.npz"))) < kept + 10
                   and proc.poll() is None and time.monotonic() < deadline):
                time.sleep(0.05)
            proc.send_signal(sig)
            stdout, stderr = proc.communicate(timeout=60)
            assert proc.returncode == rc, (sig, proc.returncode, stderr[-3000:])
            assert f"{kept} of 200 runs already done" in stdout
            now = len(list((cluster / "runs").glob("*.npz")))
            assert kept + 10 <= now < 200
            kept = now
            _wait_until_idle(address, cpus=2.0)  # the cluster dropped the driver's tasks
        second, text = _sweep(["--runs", "100", "--backend", "ray", "--address", address], cluster)
        assert f"{kept} of 200 runs already done" in text
        assert {first, *drivers, second} <= _driver_pids(address), "not run at --address"

        local = tmp_path / "local"
        _sweep(["--runs", "100", "--backend", "local", "--jobs", "1"], local)
        assert (cluster / "summary.csv").read_bytes() == (local / "summary.csv").read_bytes()
    finally:
        procs = _cluster_processes(psutil, [psutil.Process(r.pid) for r in roots
                                            if r.poll() is None], temp_dir, port)
        left = _stop(psutil, procs)
        for r in roots:
            r.wait(timeout=10)
        still = _cluster_processes(psutil, [], temp_dir, port)
        shutil.rmtree(temp_dir, ignore_errors=True)
    assert not left and not still, f"cluster processes left behind: {left or still}"

"""Worker processes die with the server (app.processes.die_with_parent).

Tried: a server killed (SIGKILL) with its worker alive, and a server gone before its worker
even armed the death signal — which is how a test suite that starts and kills servers once
left 32 series and import workers of 280 MB each behind, adopted by init."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from app.pg import _alive, _wait_gone  # the throwaway cluster's process checks

ROOT = Path(__file__).resolve().parents[1]

#: an intermediate "server": starts a spawned worker that arms die_with_parent for it, prints
#: the worker's pid once the worker is armed, then waits to be killed
SERVER = """
import multiprocessing, os, sys, time
from app.processes import die_with_parent

def worker(parent, ready):
    die_with_parent(parent)
    ready.set()
    while True:
        time.sleep(1)

if __name__ == "__main__":
    ctx = multiprocessing.get_context("spawn")
    ready = ctx.Event()
    p = ctx.Process(target=worker, args=(os.getpid(), ready))
    p.start()
    assert ready.wait(120)
    print(p.pid, flush=True)
    while True:
        time.sleep(1)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_worker_dies_when_its_server_is_killed(tmp_path: Path) -> None:
    script = tmp_path / "server.py"
    script.write_text(SERVER)
    server = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                              cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert server.stdout is not None
        worker = int(server.stdout.readline())
        assert _alive(worker)
        server.send_signal(signal.SIGKILL)
        server.wait(60)
        assert _wait_gone(worker, 60.0), f"worker {worker} outlived its killed server"
    finally:
        server.kill()
        server.wait(60)


def test_a_worker_whose_server_died_before_it_armed_exits_at_once() -> None:
    """The parent it was made for is gone (another pid is its parent now): exit, not orphan."""
    code = ("from app.processes import die_with_parent; import time; "
            "die_with_parent(1 if __import__('os').getppid() != 1 else 2); time.sleep(600)")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 0

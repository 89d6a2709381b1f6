"""SIGTERM as Ctrl-C in the process that asked for it, and as plain SIGTERM in a process forked from it."""

import os
import signal
import subprocess
import sys

import pytest

from kinet_manip.cli import TERMINATED

SCRIPT = """
import os, signal, sys, time
from kinet_manip.cli import Terminated, terminate_as_interrupt

terminate_as_interrupt()
child = os.fork()
if child == 0:  # a worker forked after the handler was installed, as a process pool's is
    time.sleep(30)
    os._exit(0)
time.sleep(0.2)
os.kill(child, signal.SIGTERM)
_, status = os.waitpid(child, 0)
print("child", os.waitstatus_to_exitcode(status), flush=True)
try:
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(5)
except Terminated:
    print("parent Terminated", flush=True)
    sys.exit(143)
"""


@pytest.mark.skipif(not hasattr(os, "fork"), reason="forks")
def test_a_forked_worker_ends_on_sigterm_without_a_traceback_while_its_parent_raises_terminated():
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=30)
    assert proc.stdout.split("\n")[:2] == [f"child {-signal.SIGTERM}", "parent Terminated"], proc.stderr
    assert proc.returncode == TERMINATED and "Traceback" not in proc.stderr

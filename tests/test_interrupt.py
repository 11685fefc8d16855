"""Ctrl-C in ``plan()`` called from Python (issue 14).

casadi swallows exceptions raised in Ipopt's iteration callback (it turns them into
User_Requested_Stop), so :func:`planner.api.plan` installs a SIGINT handler that makes the
callback stop Ipopt and then raises :class:`KeyboardInterrupt` itself. In a subprocess: warm
the solver cache with the bundled fixed_time example (5 iterations), start the same mission
squeezed into 4 s (the same NLP structure; Ipopt needs its full 500 iterations, about a
minute), send SIGINT after 1 s, and require the KeyboardInterrupt within 1.5 s; then plan the
example again in the same process: the interrupted solve leaves no state behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

CHILD = textwrap.dedent("""
    import dataclasses, signal, sys, time
    # the interactive default even when the suite runs with SIGINT ignored (nohup), which
    # the child would inherit (plan() then leaves the signal alone, as documented)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from planner.api import plan
    from slung.io.examples import load_example

    m = load_example("fixed_time")
    first = plan(m)
    hard = dataclasses.replace(m, objective=dataclasses.replace(m.objective, duration=4.0))
    handler = signal.getsignal(signal.SIGINT)
    print("start", flush=True)
    try:
        plan(hard)
        print("finished", flush=True)
    except KeyboardInterrupt:
        print(f"interrupted {time.time():.6f}", flush=True)
    assert signal.getsignal(signal.SIGINT) is handler       # the handler is restored
    again = plan(m)
    assert again.success and again.stats["iterations"] == first.stats["iterations"]
    assert abs(again.duration - first.duration) < 1e-12
    print("again ok", flush=True)
    plan(hard)                                               # uninterrupted: KeyboardInterrupt
""")


@pytest.mark.slow
def test_ctrl_c_raises_keyboard_interrupt_quickly_and_leaves_no_state():
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.Popen([sys.executable, "-c", CHILD], cwd=ROOT, env=env, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        line = p.stdout.readline()
        assert line.strip() == "start", (line, p.stderr.read() if p.poll() is not None else "")
        time.sleep(1.0)
        sent = time.time()
        p.send_signal(signal.SIGINT)
        line = p.stdout.readline().split()
        assert line and line[0] == "interrupted", (line, p.stderr.read())
        latency = float(line[1]) - sent
        assert latency < 1.5, f"KeyboardInterrupt {latency:.2f} s after SIGINT"
        assert p.stdout.readline().strip() == "again ok"
        time.sleep(0.5)
        sent = time.time()
        p.send_signal(signal.SIGINT)       # an uncaught interrupt: traceback, killed by SIGINT
        _, err = p.communicate(timeout=30)
        elapsed = time.time() - sent
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert "KeyboardInterrupt" in err.splitlines()[-1], err[-2000:]
    assert p.returncode == -signal.SIGINT      # CPython re-raises an uncaught Ctrl-C
    assert elapsed < 1.5 + 1.0, elapsed     # + interpreter shutdown
    print(f"latency {latency * 1e3:.0f} ms; uncaught: exit after {elapsed * 1e3:.0f} ms")

"""What one zenoh put costs the caller, the way an agent puts: after its loop was idle.

``python -m bench.puts [--puts K] [--idle MS]``: a ``bite router`` process and two client sessions
of this process, one subscribed to ``t/**``. Each case makes ``K`` puts of 72 bytes, sleeping
``--idle`` ms before each (an agent puts once per decision, never in a burst, and a burst would
let zenoh batch), and reports the caller thread's CPU per put (``time.thread_time``) and how many
puts the subscriber received. The cases: ``Session.put`` under a key someone subscribes to and
under one no one does, and a declared publisher for each (zenoh filters a publisher's puts on the
writer's side while no subscriber matches), and reading a publisher's matching status instead of
putting (the bus reads a decision record publisher's once, then a matching listener keeps it).
Not part of ``python -m bench``.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import zenoh

from bite.bus import free_port

from .common import table

PAYLOAD = b"x" * 72


def _session(endpoint: str) -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(c)


def _case(put: Callable[[], None], puts: int, idle: float, got: list[int]) -> tuple[float, int]:
    got[0] = 0
    spent = 0.0
    for _ in range(puts):
        time.sleep(idle)
        t = time.thread_time()
        put()
        spent += time.thread_time() - t
    time.sleep(0.3)  # the last ones arrive
    return spent / puts * 1e6, got[0]


def run(puts: int = 300, idle_ms: float = 3.0) -> list[list[object]]:
    """One row per case: name, caller CPU µs per put, puts received."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(
        [sys.executable, "-m", "bite_cli.main", "router", "--listen", endpoint], stdout=subprocess.PIPE
    )
    try:
        assert router.stdout is not None
        router.stdout.readline()
        a, b = _session(endpoint), _session(endpoint)
        got = [0]
        lock = threading.Lock()

        def heard(_: zenoh.Sample) -> None:
            with lock:
                got[0] += 1

        sub = b.declare_subscriber("t/**", heard)
        kw = {"priority": zenoh.Priority.DATA_HIGH, "congestion_control": zenoh.CongestionControl.BLOCK}
        heard_pub = a.declare_publisher("t/pub", **kw)
        unheard_pub = a.declare_publisher("u/pub", **kw)
        time.sleep(0.5)  # declarations reach the router and the publishers' matching settles
        idle = idle_ms / 1e3
        cases: list[tuple[str, Callable[[], None]]] = [
            ("Session.put, subscribed key", lambda: a.put("t/key", PAYLOAD, **kw)),
            ("Session.put, key no one subscribes to", lambda: a.put("u/key", PAYLOAD, **kw)),
            ("publisher, subscribed key", lambda: heard_pub.put(PAYLOAD)),
            ("publisher, key no one subscribes to", lambda: unheard_pub.put(PAYLOAD)),
            ("a publisher's matching status, read (no put)", lambda: unheard_pub.matching_status.matching),
            ("nothing (the measurement's own cost)", lambda: None),
        ]
        rows: list[list[object]] = []
        for name, put in cases:
            us, n = _case(put, puts, idle, got)
            rows.append([name, round(us, 1), f"{n} of {puts}"])
        for e in (heard_pub, unheard_pub, sub):
            e.undeclare()
        a.close()
        b.close()
        return rows
    finally:
        router.send_signal(signal.SIGINT)
        try:
            router.wait(10)
        except subprocess.TimeoutExpired:
            router.kill()
            router.wait(10)
        if router.stdout is not None:
            router.stdout.close()


def main(argv: list[str] | None = None) -> None:
    """Print the table."""
    summary = __doc__.splitlines()[0] if __doc__ else None
    p = argparse.ArgumentParser(prog="python -m bench.puts", description=summary)
    p.add_argument("--puts", type=int, default=300, help="puts per case, default 300")
    p.add_argument("--idle", type=float, default=3.0, help="ms slept before each put, default 3")
    args = p.parse_args(argv)
    rows = run(args.puts, args.idle)
    title = f"{args.puts} puts per case, {args.idle} ms idle before each"
    print(table(title, ["case", "caller CPU µs/put", "received"], rows))


if __name__ == "__main__":
    main()

"""VMC streaming on loopback: 10,000 frames at a steady rate, none lost (one JSON line).

    .venv/bin/python benchmarks/vmc_stream.py [--frames 10000] [--rate 240]

A python-osc ``BlockingOSCUDPServer`` on 127.0.0.1 (its own thread) receives what
:class:`animator.export.vmc.VmcStreamer` sends: one bundle per frame with ``/VMC/Ext/T``, a
``/VMC/Ext/Blend/Val`` for every channel and ``/VMC/Ext/Blend/Apply``. Frames are paced at
``--rate`` Hz (a webcam gives 30-60; VSeeFace renders at 60+). Reported: frames sent and
received complete (every channel, right values), lost, the achieved send rate, and the
per-frame send time (building the bundle + the UDP send).
"""

import argparse
import json
import os
import socket
import sys
import threading
import time

import numpy as np

sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..")))

from pythonosc.dispatcher import Dispatcher  # noqa: E402
from pythonosc.osc_server import BlockingOSCUDPServer  # noqa: E402

from animator.export.channels import default_channel_map  # noqa: E402
from animator.export.vmc import VmcStreamer  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--rate", type=float, default=240.0, help="frames per second to send")
    a = ap.parse_args()

    cmap = default_channel_map()
    names = list(cmap.names)
    frames = {}
    cur = {}

    def on_time(addr, t):
        cur.clear()
        cur["t"] = t

    def on_val(addr, name, value):
        cur[name] = value

    def on_apply(addr):
        k = int(round(cur.get("t", -1) * a.rate))
        frames[k] = dict(cur)

    d = Dispatcher()
    d.map("/VMC/Ext/T", on_time)
    d.map("/VMC/Ext/Blend/Val", on_val)
    d.map("/VMC/Ext/Blend/Apply", on_apply)
    server = BlockingOSCUDPServer(("127.0.0.1", 0), d)
    server.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    th = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    th.start()

    rng = np.random.default_rng(0)
    acts = rng.uniform(0, 1, (a.frames, 6))
    expected = cmap.values(acts).astype(np.float32)
    send_ms = np.empty(a.frames)
    period = 1.0 / a.rate
    with VmcStreamer(f"osc://127.0.0.1:{server.server_address[1]}", cmap) as s:
        t0 = time.perf_counter()
        for k in range(a.frames):
            due = t0 + k * period
            while True:  # sleep most of the wait, spin the last half millisecond
                left = due - time.perf_counter()
                if left <= 0:
                    break
                time.sleep(left - 0.0005 if left > 0.001 else 0)
            ts = time.perf_counter()
            s.send(acts[k], t=k * period)
            send_ms[k] = (time.perf_counter() - ts) * 1e3
        elapsed = time.perf_counter() - t0
        sent, failed = s.frames_sent, s.frames_failed
    end = time.monotonic() + 10
    while len(frames) < a.frames and time.monotonic() < end:
        time.sleep(0.02)
    server.shutdown()
    server.server_close()

    complete = sum(1 for k in range(a.frames) if k in frames and all(n in frames[k] for n in names)
                   and np.allclose([frames[k][n] for n in names], expected[k], atol=1e-6))
    print(json.dumps({
        "benchmark": "vmc_stream", "frames": a.frames, "channels": len(names), "target_hz": a.rate,
        "achieved_hz": round(a.frames / elapsed, 1) if elapsed > 0 else None,
        "sent": sent, "send_failed": failed, "received_complete": complete, "lost": a.frames - complete,
        "send_ms_median": round(float(np.median(send_ms)), 4), "send_ms_p99": round(float(np.percentile(send_ms, 99)), 4),
        "seconds": round(elapsed, 1),
        "ok": complete == a.frames and a.frames / elapsed >= 60.0,
    }))


if __name__ == "__main__":
    main()

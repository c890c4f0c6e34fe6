"""Several cameras that are not ours (eclipse-zenoh), each publishing faster than the cell serves.

usage: burst_cameras.py ENDPOINT CELL CAMERAS FRAMES RATE_HZ IMAGE...

Cameras "<N>c1".."<N>c<N>" each put FRAMES frames at RATE_HZ (named "<camera>-<i>", the images in turn),
all at once, then wait until each camera's last frame is served (it is never replaced: nothing
comes after it). Prints {"<camera>": {"put": FRAMES, "results": [...]}}.
"""
import json, os, sys, threading, time
import zenoh
from results import Grasps, connect

endpoint, cell, n, frames, rate, files = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]), sys.argv[6:]
session = connect(endpoint)
# Named by the run (2c1, 2c2; 4c1, ...): a cell counts each camera's frames over its life.
cameras = [f"{n}c{c}" for c in range(1, n + 1)]
grasps = Grasps(session, cell, cameras)
payloads = [open(f, "rb").read() for f in files]


def camera(c):
    start = time.monotonic()
    for i in range(frames):
        # Paced by the clock: a camera's rate does not depend on the cell.
        time.sleep(max(0.0, start + i / rate - time.monotonic()))
        # BLOCK: a put's default congestion control drops the frame when the link's queue is
        # full (four cameras at 40 Hz on a loaded machine fill it), and a frame the cell never
        # receives is neither served nor counted.
        session.put(
            f"grasp/{cell}/camera/{c}/image",
            payloads[i % len(payloads)],
            encoding=zenoh.Encoding.IMAGE_PNG,
            attachment=f"{c}-{i}",
            congestion_control=zenoh.CongestionControl.BLOCK,
        )


threads = [threading.Thread(target=camera, args=(c,)) for c in cameras]
for t in threads:
    t.start()
for t in threads:
    t.join()
last = lambda c: any(m["image"] == f"{c}-{frames - 1}" for m in grasps.got[c])
with grasps.arrived:
    if not grasps.arrived.wait_for(lambda: all(last(c) for c in cameras), timeout=120):
        sys.exit("the cameras' last frames were not all served in 120 s")
print(json.dumps({c: {"put": frames, "results": grasps.got[c]} for c in cameras}))
sys.stdout.flush()
session.close()
os._exit(0)

"""Publish-to-grasps latency of a live cell, as a camera sees it (eclipse-zenoh).

usage: live_latency.py ENDPOINT CELL FRAMES RATE_HZ IMAGE...

Puts FRAMES frames (the images in turn, each named by its file) on camera 1 at RATE_HZ and
times each from the put to its grasps arriving; prints one JSON line: frames, received,
dropped, p50_ms, p99_ms, mean_ms.
"""
import json, os, sys, threading, time
import zenoh
from live_client import connect

endpoint, cell, frames, rate, files = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), sys.argv[5:]
session = connect(endpoint)
payloads = [(os.path.basename(f), open(f, "rb").read()) for f in files]
put_at, latency, last = {}, [], {"dropped": 0}
done = threading.Event()


def on_grasps(sample):
    now = time.monotonic()
    m = json.loads(sample.payload.to_bytes())
    latency.append((now - put_at[m["seq"]]) * 1e3)
    last["dropped"] = m["dropped"]
    if m["seq"] == frames:
        done.set()


sub = session.declare_subscriber(f"grasp/{cell}/camera/1/grasps", on_grasps)
start = time.monotonic()
for i in range(frames):
    # The camera's clock: frame i goes out at start + i / rate.
    time.sleep(max(0.0, start + i / rate - time.monotonic()))
    name, data = payloads[i % len(payloads)]
    put_at[i + 1] = time.monotonic()
    session.put(f"grasp/{cell}/camera/1/image", data, encoding=zenoh.Encoding.IMAGE_PNG, attachment=name)
done.wait(60)
lat = sorted(latency)
pick = lambda q: lat[min(len(lat) - 1, int(q * len(lat)))] if lat else None
print(json.dumps({"frames": frames, "received": len(lat), "dropped": last["dropped"], "p50_ms": pick(0.5), "p99_ms": pick(0.99), "mean_ms": sum(lat) / len(lat) if lat else None}))
sys.stdout.flush()
os._exit(0)

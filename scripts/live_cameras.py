"""Several cameras above a live cell's capacity (eclipse-zenoh): is each served its share?

usage: live_cameras.py ENDPOINT CELL CAMERAS RATE_HZ SECONDS IMAGE...

Each of CAMERAS cameras ("<N>c1".."<N>cN", ids of their own so that runs against one cell do
not share a camera's frame count) puts the images in turn at RATE_HZ for SECONDS. Prints one
JSON line per camera (served frames, its share of the mean, frames dropped, p50/p99 age of a
served frame from its put) and a summary line.
"""
import json, os, sys, threading, time
import zenoh
from live_client import connect

endpoint, cell, cameras, rate, seconds, files = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5]), sys.argv[6:]
session = connect(endpoint)
payloads = [(os.path.basename(f), open(f, "rb").read()) for f in files]
ids = [f"{cameras}c{c + 1}" for c in range(cameras)]
put_at = {c: {} for c in ids}
ages = {c: [] for c in ids}
dropped = {c: 0 for c in ids}
lock = threading.Lock()


def on_grasps(sample):
    now = time.monotonic()
    m = json.loads(sample.payload.to_bytes())
    with lock:
        c = m["camera"]
        ages[c].append((now - put_at[c][m["seq"]]) * 1e3)
        dropped[c] = max(dropped[c], m["dropped"])


subs = [session.declare_subscriber(f"grasp/{cell}/camera/{c}/grasps", on_grasps) for c in ids]


def camera(c):
    start, i = time.monotonic(), 0
    while time.monotonic() - start < seconds:
        # The camera's clock: frame i goes out at start + i / rate.
        time.sleep(max(0.0, start + i / rate - time.monotonic()))
        name, data = payloads[i % len(payloads)]
        with lock:
            put_at[c][i + 1] = time.monotonic()
        session.put(f"grasp/{cell}/camera/{c}/image", data, encoding=zenoh.Encoding.IMAGE_PNG, attachment=name)
        i += 1


threads = [threading.Thread(target=camera, args=(c,)) for c in ids]
for t in threads:
    t.start()
for t in threads:
    t.join()
# The frames still waiting are served within a search or two.
time.sleep(2.0)
served = {c: len(ages[c]) for c in ids}
mean = sum(served.values()) / cameras
for c in ids:
    a = sorted(ages[c])
    q = lambda f: round(a[min(len(a) - 1, int(f * len(a)))], 1) if a else None
    print(json.dumps({"camera": c, "served": served[c], "share_of_mean": round(served[c] / mean, 3) if mean else None, "dropped": dropped[c], "put": len(put_at[c]), "age_p50_ms": q(0.5), "age_p99_ms": q(0.99)}))
print(json.dumps({"cameras": cameras, "rate_hz": rate, "seconds": seconds, "served_per_s": round(sum(served.values()) / seconds, 1), "share_min": min(served[c] / mean for c in ids), "share_max": max(served[c] / mean for c in ids)}))
sys.stdout.flush()
os._exit(0)

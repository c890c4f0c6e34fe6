"""A camera and a controller that are not ours: eclipse-zenoh from PyPI against a live cell.

usage: client.py ENDPOINT CELL IMAGE...

Camera "1" puts each image (PNG, or JPEG for a .jpg; its file name as the attachment) at 2 Hz at most, the next
only once the previous one's grasps arrived, so none is replaced; camera "2" puts three bad
payloads (not an image, another encoding, a truncated PNG, 100 MB); then one detect query with the
first image. Prints one JSON object:
{"camera1": [...], "camera2": [...], "detect": {...}}.
"""
import json, os, sys, time
import zenoh
from results import Grasps, connect

endpoint, cell, files = sys.argv[1], sys.argv[2], sys.argv[3:]
session = connect(endpoint)
grasps = Grasps(session, cell, ["1", "2"])
got, wait_for = grasps.got, grasps.wait_for

for i, f in enumerate(files):
    started = time.monotonic()
    encoding = zenoh.Encoding.IMAGE_JPEG if f.endswith(".jpg") else zenoh.Encoding.IMAGE_PNG
    with open(f, "rb") as fh:
        session.put(f"grasp/{cell}/camera/1/image", fh.read(), encoding=encoding, attachment=os.path.basename(f))
    wait_for("1", i + 1)
    # A 2 Hz camera: the next frame no sooner than 0.5 s after this one.
    time.sleep(max(0.0, 0.5 - (time.monotonic() - started)))

session.put(f"grasp/{cell}/camera/2/image", b"not an image", encoding=zenoh.Encoding.IMAGE_PNG)
wait_for("2", 1)
session.put(f"grasp/{cell}/camera/2/image", b"hello", encoding=zenoh.Encoding.TEXT_PLAIN)
wait_for("2", 2)
with open(files[0], "rb") as fh:
    png = fh.read()
session.put(f"grasp/{cell}/camera/2/image", png[: len(png) // 2], encoding=zenoh.Encoding.IMAGE_PNG)
wait_for("2", 3)
# Blocking: a put that zenoh fragments is otherwise dropped when its queue is full.
session.put(f"grasp/{cell}/camera/2/image", bytes(100 << 20), encoding=zenoh.Encoding.IMAGE_PNG, congestion_control=zenoh.CongestionControl.BLOCK)
wait_for("2", 4)

with open(files[0], "rb") as fh:
    replies = list(session.get(f"grasp/{cell}/detect", payload=fh.read(), encoding=zenoh.Encoding.IMAGE_PNG, attachment=os.path.basename(files[0]), timeout=60.0))
detect = [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
if len(detect) != 1:
    sys.exit(f"detect: {len(detect)} replies")
print(json.dumps({"camera1": got["1"], "camera2": got["2"], "detect": detect[0]}))
sys.stdout.flush()
session.close()
os._exit(0)

"""A live cell with users (zenoh's access control), driven by clients that are not ours.

usage: access_client.py ENDPOINT CELL PNG   (users camera-1, camera-2, controller; password
"<user>-secret")

camera-1 puts a frame named "intruder-1" on camera 2's key, then its own frames; the controller
puts "intruder-2" on camera 2's key and queries detect (its query is answered after the put
was filed, the same session's messages arriving in order); camera-2 puts its own frames. camera-1
also subscribes to camera 2's grasps and queries detect, and a wrong password tries to connect.
Prints {"camera1": [...], "camera2": [...], "camera2_seen_by_camera1": N, "detect": {...},
"detect_replies_to_camera": N, "wrong_password": "..."}.
"""
import json, os, sys, threading
import zenoh
from results import Grasps, connect

endpoint, cell, png_path = sys.argv[1], sys.argv[2], sys.argv[3]
png = open(png_path, "rb").read()
as_user = lambda user: connect(endpoint, user, f"{user}-secret")
controller, camera1, camera2 = as_user("controller"), as_user("camera-1"), as_user("camera-2")
grasps = Grasps(controller, cell, ["1", "2"])
got, wait_for = grasps.got, grasps.wait_for
seen = []
spy = camera1.declare_subscriber(f"grasp/{cell}/camera/2/grasps", lambda s: seen.append(1))
key = lambda camera: f"grasp/{cell}/camera/{camera}/image"
put = lambda session, camera, name: session.put(key(camera), png, encoding=zenoh.Encoding.IMAGE_PNG, attachment=name)

# camera-1 on camera 2's key, then on its own, twice: were the first put filed, the cell would
# serve camera 2 between camera 1's two frames (cameras in turn).
put(camera1, "2", "intruder-1")
for n in range(2):
    put(camera1, "1", f"own-1-{n}")
    wait_for("1", n + 1)
# The controller puts a frame, then queries: the reply comes after the put was filed, if it was.
put(controller, "2", "intruder-2")
replies = list(controller.get(f"grasp/{cell}/detect", payload=png, encoding=zenoh.Encoding.IMAGE_PNG, attachment="query", timeout=60.0))
detect = [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
for n in range(2):
    put(camera2, "2", f"own-2-{n}")
    wait_for("2", n + 1)
# A camera may not query detect: no reply comes (the cell's queryable is not even declared to it).
camera_replies = [r for r in camera1.get(f"grasp/{cell}/detect", payload=png, encoding=zenoh.Encoding.IMAGE_PNG, timeout=5.0) if r.ok is not None]
try:
    connect(endpoint, "camera-1", "wrong").close()
    wrong = "connected"
except Exception as e:  # zenoh raises ZError
    wrong = f"refused: {e}"
print(json.dumps({"camera1": got["1"], "camera2": got["2"], "camera2_seen_by_camera1": len(seen), "detect": detect[0] if detect else None, "detect_replies_to_camera": len(camera_replies), "wrong_password": wrong}))
sys.stdout.flush()
os._exit(0)

"""A camera with depth, not ours (eclipse-zenoh): for each colour frame, its depth first.

usage: rgbd_client.py ENDPOINT CELL PNG...   (each PNG's depth is the pcdNNNNd.tiff beside it)

Camera "1" puts each frame's depth (image/tiff, float32 metres, named as the colour frame) and
then its colour frame, waiting for its grasps before the next; camera "3" puts a colour frame
with no depth. Prints {"camera1": [...], "camera3": [...]}.
"""
import json, os, sys
import zenoh
from results import Grasps, connect

endpoint, cell, files = sys.argv[1], sys.argv[2], sys.argv[3:]
session = connect(endpoint)
grasps = Grasps(session, cell, ["1", "3"])
got, wait_for = grasps.got, grasps.wait_for

for i, f in enumerate(files):
    name = os.path.basename(f)
    depth = f[: -len("r.png")] + "d.tiff"
    with open(depth, "rb") as fh:
        session.put(f"grasp/{cell}/camera/1/depth", fh.read(), encoding=zenoh.Encoding("image/tiff"), attachment=name)
    with open(f, "rb") as fh:
        session.put(f"grasp/{cell}/camera/1/image", fh.read(), encoding=zenoh.Encoding.IMAGE_PNG, attachment=name)
    wait_for("1", i + 1)
with open(files[0], "rb") as fh:
    session.put(f"grasp/{cell}/camera/3/image", fh.read(), encoding=zenoh.Encoding.IMAGE_PNG, attachment=os.path.basename(files[0]))
wait_for("3", 1)
print(json.dumps({"camera1": got["1"], "camera3": got["3"]}))
sys.stdout.flush()
session.close()
os._exit(0)

"""A camera with depth, not ours (eclipse-zenoh): for each colour frame, its depth first.

usage: rgbd_client.py ENDPOINT CELL PNG...   (each PNG's depth is the pcdNNNNd.tiff beside it)

Camera "1" puts each frame's depth (image/tiff, float32 metres, named as the colour frame) and
then its colour frame, waiting for its grasps before the next; camera "3" puts a colour frame
with no depth. Prints {"camera1": [...], "camera3": [...]}.
"""
import json, os, sys, threading
import zenoh

endpoint, cell, files = sys.argv[1], sys.argv[2], sys.argv[3:]
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
session = zenoh.open(conf)
got = {"1": [], "3": []}
arrived = threading.Condition()


def on_grasps(sample):
    with arrived:
        got[str(sample.key_expr).split("/")[3]].append(json.loads(sample.payload.to_bytes()))
        arrived.notify_all()


subs = [session.declare_subscriber(f"grasp/{cell}/camera/{c}/grasps", on_grasps) for c in got]


def wait_for(camera, n):
    with arrived:
        if not arrived.wait_for(lambda: len(got[camera]) >= n, timeout=120):
            sys.exit(f"camera {camera}: {len(got[camera])} of {n} results in 120 s")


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

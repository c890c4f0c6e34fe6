"""Two cameras that are not ours (eclipse-zenoh) publishing without pause until told to stop.

usage: steady_cameras.py ENDPOINT CELL STOP_FILE IMAGE...

Each round, cameras "1" and "2" each put the next image (PNG, named by its file) and wait for
both grasps. Once STOP_FILE exists, 10 more rounds, then prints {"1": [...], "2": [...]}.
"""
import json, os, sys
import zenoh
from results import Grasps, connect

endpoint, cell, stop_file, files = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
session = connect(endpoint)
grasps = Grasps(session, cell, ["1", "2"])
rounds, after = 0, None
while after is None or rounds < after:
    f = files[rounds % len(files)]
    png = open(f, "rb").read()
    for camera in ("1", "2"):
        session.put(f"grasp/{cell}/camera/{camera}/image", png, encoding=zenoh.Encoding.IMAGE_PNG, attachment=os.path.basename(f))
    rounds += 1
    for camera in ("1", "2"):
        grasps.wait_for(camera, rounds)
    if after is None and os.path.exists(stop_file):
        after = rounds + 10
    if rounds > 5000:
        sys.exit("no stop file after 5000 rounds")
print(json.dumps(grasps.got))
sys.stdout.flush()
session.close()
os._exit(0)

"""What the tests' live clients share: the zenoh client session (scripts/live_client.py), and the
grasps each camera got."""
import json, os, sys, threading

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "scripts"))
from live_client import connect  # noqa: E402,F401  (the clients import it from here)


class Grasps:
    """Subscribes to the cameras' grasps keys; `wait_for` waits for the results themselves."""

    def __init__(self, session, cell, cameras):
        self.got = {c: [] for c in cameras}
        self.arrived = threading.Condition()
        self.subs = [session.declare_subscriber(f"grasp/{cell}/camera/{c}/grasps", self.on_grasps) for c in cameras]

    def on_grasps(self, sample):
        camera = str(sample.key_expr).split("/")[3]
        with self.arrived:
            self.got[camera].append(json.loads(sample.payload.to_bytes()))
            self.arrived.notify_all()

    def wait_for(self, camera, n):
        with self.arrived:
            if not self.arrived.wait_for(lambda: len(self.got[camera]) >= n, timeout=120):
                sys.exit(f"camera {camera}: {len(self.got[camera])} of {n} results in 120 s")

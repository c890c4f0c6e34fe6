"""What the live cell's Python clients share (the benchmarks here, the tests' clients): a zenoh
client session to a cell's endpoint, with no scouting, as `user` when the cell has users."""
import json
import zenoh


def connect(endpoint, user=None, password=None):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return zenoh.open(conf)

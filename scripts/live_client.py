"""What the live cell's Python clients share (the benchmarks here, the tests' clients): a zenoh
client session to a cell's endpoint, with no scouting."""
import json
import zenoh


def connect(endpoint):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)

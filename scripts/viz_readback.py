#!/usr/bin/env python3
"""Reads coworker's viz.mcap replays back with the Python `mcap` reader (an
independent implementation) and checks what Foxglove needs: the profile-less
JSON channels /coworker/scene (foxglove.SceneUpdate, jsonschema) and
/coworker/events (foxglove.Log), every message valid JSON, log times
non-decreasing, one scene per sensor step with worker, prediction and arm
entities whose timestamps equal the log time; an audit replay (`audit --viz`)
with the robot's links and every sampled person (body disc, S_p circle) per
scene. Exit 1 on the first problem.

usage: viz_readback.py FILE.viz.mcap...
"""
import json
import sys

from mcap.reader import make_reader


def check(path):
    scenes = events = 0
    last = -1
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        chans = {c.topic: c for c in summary.channels.values()}
        schemas = summary.schemas
        want = {"/coworker/scene": "foxglove.SceneUpdate", "/coworker/events": "foxglove.Log"}
        for topic, name in want.items():
            c = chans.get(topic)
            assert c is not None, f"{path}: no channel {topic}"
            assert c.message_encoding == "json", f"{path}: {topic} is {c.message_encoding}"
            s = schemas[c.schema_id]
            assert s.name == name and s.encoding == "jsonschema", f"{path}: {topic} schema {s.name}/{s.encoding}"
            json.loads(s.data)
        for schema, channel, msg in r.iter_messages():
            assert msg.log_time >= last, f"{path}: log time goes back at {msg.log_time}"
            last = msg.log_time
            doc = json.loads(msg.data)
            if channel.topic == "/coworker/scene":
                ids = [e["id"] for e in doc["entities"]]
                for e in doc["entities"]:
                    t = e["timestamp"]["sec"] * 1_000_000_000 + e["timestamp"]["nsec"]
                    assert t == msg.log_time, f"{path}: entity time {t} != log time {msg.log_time}"
                if ids[0] == "robot":
                    # An audit replay: the recorded robot's links, then each
                    # person sampled at this time (body disc and S_p circle).
                    links = doc["entities"][0]["lines"][0]["points"]
                    assert len(links) >= 2, f"{path}: robot has {len(links)} points"
                    assert len(ids) >= 2 and all(i.startswith("person/") for i in ids[1:]), f"{path}: entities {ids}"
                    for e in doc["entities"][1:]:
                        assert len(e["spheres"]) == 2, f"{path}: {e['id']} has {len(e['spheres'])} spheres"
                else:
                    assert ids[:3] == ["worker", "prediction", "arm"], f"{path}: entities {ids}"
                    arm = doc["entities"][2]["lines"][0]["points"]
                    assert len(arm) == 3, f"{path}: arm has {len(arm)} points"
                scenes += 1
            else:
                assert doc["level"] in (2, 3) and doc["message"], f"{path}: bad log {doc}"
                events += 1
    assert scenes > 0, f"{path}: no scenes"
    return scenes, events


def main():
    if len(sys.argv) < 2:
        print(__doc__)
        return 2
    total = [0, 0]
    for p in sys.argv[1:]:
        s, e = check(p)
        total[0] += s
        total[1] += e
    print(f"viz.mcap read back by Python mcap: {len(sys.argv) - 1} files, {total[0]} scenes, {total[1]} events")
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Write the speed issue's whole-process ingest recording: N PointStamped
messages (a worker at 33 Hz on /worker/position) as a rosbag2 directory
written by Python rosbags (MCAP storage), its MCAP then rewritten by the
Python mcap writer in zstd chunks of 768 KiB, as rosbag2 records them.

    .venv/bin/python scripts/make_ingest_mcap.py 1000000 /tmp/mc/ingest
"""
import math, shutil, sys
from pathlib import Path
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import StoragePlugin
from rosbags.typesys import Stores, get_typestore
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter, CompressionType
N = int(sys.argv[1]); out = Path(sys.argv[2])
if out.exists(): shutil.rmtree(out)
ts = get_typestore(Stores.ROS2_HUMBLE)
PS = ts.types['geometry_msgs/msg/PointStamped']; H = ts.types['std_msgs/msg/Header']; T = ts.types['builtin_interfaces/msg/Time']; P = ts.types['geometry_msgs/msg/Point']
T0 = 1_767_603_600_000_000_000; PER = 30_303_030
with Writer(out, version=8, storage_plugin=StoragePlugin.MCAP) as w:
    c = w.add_connection('/worker/position', PS.__msgtype__, typestore=ts)
    for i in range(N):
        ns = T0 + i * PER; t = i * 0.0303
        m = PS(header=H(stamp=T(sec=ns // 10**9, nanosec=ns % 10**9), frame_id='cell'), point=P(x=1.2 * math.sin(0.5 * t), y=0.9 + 0.1 * math.cos(0.3 * t), z=0.0))
        w.write(c, ns, ts.serialize_cdr(m, PS.__msgtype__))
f = next(out.glob('*.mcap')); tmp = f.with_suffix('.tmp')
with open(f, 'rb') as src, open(tmp, 'wb') as dst:
    r = make_reader(src); mw = McapWriter(dst, chunk_size=768 * 1024, compression=CompressionType.ZSTD)
    mw.start(profile=r.get_header().profile, library='rosbags+mcap zstd')
    sch = {}; chs = {}
    for s, ch, msg in r.iter_messages():
        if s.id not in sch: sch[s.id] = mw.register_schema(s.name, s.encoding, s.data)
        if ch.id not in chs: chs[ch.id] = mw.register_channel(ch.topic, ch.message_encoding, sch[s.id], ch.metadata)
        mw.add_message(chs[ch.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
    mw.finish()
tmp.replace(f); print(f, f.stat().st_size)

#!/usr/bin/env python3
"""Read an audit directory's hive partitions with DuckDB, as one table per kind.

Usage:
    .venv/bin/python scripts/hive_readback.py AUDIT_DIR

`coworker audit` writes DIR/{series,findings,deliveries}/<partition>/part.parquet
with the partition keys in the path only (participant=A/trial=03 for a dataset's
trials, recording=<stem> for bare recordings). This reads each kind as one table
with DuckDB's hive partitioning (an independent Parquet reader) and checks it
against DIR/audit-summary.json:

* per partition, the rows of `series` are the audited samples, of `findings` the
  findings, of `deliveries` the deliveries (missed ones counted too);
* per partition, min(separation_m) of `series` is the summary's minimum, bit for bit;
* the key columns are in the path only (a single file has no participant,
  trial or recording column);
* DuckDB infers trial=03 as an integer; read with hive_types={'trial': 'VARCHAR'}
  the key keeps its zero padding, so it names the partition exactly.

Exit status 1 on the first difference, 2 on usage errors.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

try:
    import duckdb
except ImportError:  # pragma: no cover
    print("duckdb is not installed (pip install -r scripts/requirements.txt)", file=sys.stderr)
    sys.exit(2)


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__)
        return 2
    d = Path(sys.argv[1])
    s = json.loads((d / "audit-summary.json").read_text())
    recs = {r["partition"]: r for r in s["recordings"]}
    con = duckdb.connect()
    keys = sorted({kv.split("=")[0] for p in recs for kv in p.split("/")})
    depth = len(next(iter(recs)).split("/"))
    if any(len(p.split("/")) != depth for p in recs):
        raise SystemExit(f"{d}: partitions of different depths {sorted(recs)}; read them apart")
    glob = "/".join(["*"] * depth)
    want = {"series": "samples", "findings": "findings", "deliveries": "deliveries"}
    for table, field in want.items():
        files = f"{d}/{table}/{glob}/part.parquet"
        types = ", ".join(f"'{k}': 'VARCHAR'" for k in keys)
        rel = f"read_parquet('{files}', hive_partitioning=true, hive_types={{{types}}})"
        cols = [c[0] for c in con.sql(f"describe select * from {rel}").fetchall()]
        for k in keys:
            if k not in cols:
                raise SystemExit(f"{table}: key {k} missing from {cols}")
        one = next((d / table).glob(f"{glob}/part.parquet"))
        own = [c[0] for c in con.sql(f"describe select * from read_parquet('{one}', hive_partitioning=false)").fetchall()]
        if any(k in own for k in keys):
            raise SystemExit(f"{one}: key columns inside the file: {own}")
        part = " || '/' || ".join(f"'{k}=' || {k}" for k in keys)
        extra = ", min(separation_m)" if table == "series" else ""
        rows = con.sql(f"select {part} as p, count(*){extra} from {rel} group by p").fetchall()
        got = {r[0]: r[1:] for r in rows}
        for p, r in recs.items():
            n = got.get(p, (0,))[0]
            if n != r[field]:
                raise SystemExit(f"{table} {p}: {n} rows, the summary says {field} = {r[field]}")
            if table == "series" and r["samples"] and got[p][1] != r["min_separation_m"]:
                raise SystemExit(f"series {p}: min separation {got[p][1]!r} != {r['min_separation_m']!r}")
        if table == "series" and "trial" in keys:
            inferred = con.sql(f"select typeof(trial) from read_parquet('{files}', hive_partitioning=true) limit 1").fetchall()[0][0]
            if inferred not in ("BIGINT", "INTEGER"):
                raise SystemExit(f"trial inferred as {inferred}, expected an integer")
    print(f"{d}: {len(recs)} partitions ({', '.join(keys)}) read by DuckDB {duckdb.__version__} as one table "
          f"each for series, findings and deliveries; rows and minima equal the summary")
    return 0


if __name__ == "__main__":
    sys.exit(main())

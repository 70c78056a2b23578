"""How long `wmds.core.codec.encode_records` takes per record (1000 small POI records into
1400-byte datagrams, best of 15); prints one JSON line. Run it on two trees to compare."""

from __future__ import annotations

import json
import time

from wmds.core.codec import encode_records
from wmds.core.record import Record
from wmds.core.vclock import Dot, VersionVector


def main() -> None:
    value = {"x": 1.5, "y": 2.0, "label": "door"}
    records = [
        Record("pois", f"/pois/p{i}", value, Dot("node-a", i + 1), VersionVector())
        for i in range(1000)
    ]
    times = []
    for _ in range(15):
        started = time.perf_counter()
        encode_records("sender", "pois", 0, 0, records, 1400)
        times.append(time.perf_counter() - started)
    print(json.dumps({"encode_us_per_record": round(min(times) / len(records) * 1e6, 3)}))


if __name__ == "__main__":
    main()

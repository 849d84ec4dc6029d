"""Generates golden_frames.json with the Python codec (cantools); run once, committed.

python deploy/tests/data/make_golden.py > deploy/tests/data/golden_frames.json
"""

import json

import numpy as np
from taps_gym.deploy.codec import Codec

codec = Codec()
rng = np.random.default_rng(7)
out = []
for m in codec.db.messages:
    spec = codec._by_name[m.name]
    sigs = [s for s in m.signals if s.name not in (spec.crc, spec.counter)]
    cases = [
        {s.name: float(s.minimum) for s in sigs},
        {s.name: float(s.maximum) for s in sigs},
        {s.name: 0.0 for s in sigs},
    ]
    for _ in range(6):
        case = {}
        for s in sigs:
            lo, hi = float(s.minimum), float(s.maximum)
            if s.is_float or s.scale != 1:
                case[s.name] = float(rng.uniform(lo, hi))
            else:
                case[s.name] = int(rng.integers(int(lo), int(hi) + 1))
        cases.append(case)
    for k, case in enumerate(cases):
        counter = (3 * k + len(out)) % 16
        data = codec.payload(m.name, case, counter)
        out.append({"message": m.name, "counter": counter, "values": case, "hex": data.hex()})
print(json.dumps(out, indent=1))

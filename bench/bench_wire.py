"""The step message's sample encoding on the wire: size and decode time, against JSON lists.

One quick-profile step (350 samples x 13 channels, codes as the WIMU sends them) as the
protocol's `samples` (base64 of little-endian arrays, app.contracts.protocol.Samples) and as
the plain JSON lists a naive encoding would send. Medians over repeats.

Run: .venv/bin/python -m bench wire  -> table on stdout, JSON in bench/results/wire.json
"""
from __future__ import annotations

import json
import statistics
import time

import numpy as np

from app.contracts.channels import CHANNELS
from app.contracts.protocol import Samples
from bench.common import print_table, write_results

N_SAMPLES, SAMPLE_RATE_HZ, REPEATS = 350, 200.0, 200


def _median_s(work) -> float:
    times = []
    for _ in range(REPEATS):
        began = time.perf_counter()
        work()
        times.append(time.perf_counter() - began)
    return statistics.median(times)


def main() -> int:
    rng = np.random.default_rng(1)
    t_s = np.arange(N_SAMPLES) / SAMPLE_RATE_HZ
    rate_dps = 300.0 + rng.normal(0.0, 0.05, N_SAMPLES)
    codes = np.rint(2200 + rng.normal(0.0, 3.0, (N_SAMPLES, len(CHANNELS)))).astype(np.int32)
    encoded = Samples.from_arrays(t_s, rate_dps, codes).model_dump_json()
    as_lists = json.dumps({"t_s": t_s.tolist(), "table_rate_dps": rate_dps.tolist(),
                           "codes": codes.tolist()})

    def decode_encoded() -> None:
        Samples.model_validate_json(encoded).arrays()

    def decode_lists() -> None:
        data = json.loads(as_lists)
        np.asarray(data["t_s"]), np.asarray(data["table_rate_dps"]), np.asarray(data["codes"])

    encoded_ms, lists_ms = 1e3 * _median_s(decode_encoded), 1e3 * _median_s(decode_lists)
    rows = [{"encoding": "b64-le/1 (protocol)", "bytes": len(encoded), "decode_ms": encoded_ms},
            {"encoding": "JSON lists", "bytes": len(as_lists), "decode_ms": lists_ms}]
    print_table(rows, ["encoding", "bytes", "decode_ms"])
    print(f"b64-le/1 is {100 * (1 - len(encoded) / len(as_lists)):.0f} % smaller and decodes "
          f"{lists_ms / encoded_ms:.1f}x faster (medians of {REPEATS})")
    write_results("wire", {"samples": N_SAMPLES, "channels": len(CHANNELS), "rows": rows})
    return 0

"""Packets decoded per second on one core: TinyOS deframing → AM parse → payload → range check.

Goal (issue 2): over 100,000 packets/s, more than 40x what a 921,600-baud line can carry.
The stream is what SimBaseStation sends for a unit on a turning table, so escapes occur at
their natural rate. Decoding runs through TinyOsBaseStation.decode (the reader's own path,
minus the port), fed in read-sized chunks.

Run: .venv/bin/python bench/bench_decode.py   → table on stdout, JSON in bench/results/decode.json
"""
from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent.devices import tinyos, wimu_packet  # noqa: E402
from agent.devices.base_station import TinyOsBaseStation  # noqa: E402
from agent.sim.wimu import SensorModel, UnitTruth, kinematics  # noqa: E402
from app.contracts.orientation import Mount  # noqa: E402

N_PACKETS = 100_000
SAMPLE_RATE_HZ = 200.0
LINE_BAUD = 921_600
REPEATS = 3


def make_stream(n_packets: int) -> bytes:
    truth = UnitTruth.from_seed(1)
    t_s = np.arange(n_packets) / SAMPLE_RATE_HZ
    rate_dps = np.full(n_packets, 300.0)
    omega, force, field = kinematics(Mount.parse("+z"), 0.1, 0.0, rate_dps * t_s, rate_dps,
                                     np.zeros(n_packets))
    codes = SensorModel(truth, SAMPLE_RATE_HZ, seed=1).sample(
        t_s, omega, force, field, truth.temperature_degC(t_s))
    payloads = wimu_packet.encode_payloads(truth.unit_id, np.arange(n_packets) & 0xFFFF, codes)
    size = wimu_packet.PAYLOAD_BYTES
    return b"".join(
        tinyos.encode_frame(tinyos.build_packet(payloads[i * size:(i + 1) * size],
                                                wimu_packet.WIMU_AM_TYPE, src=truth.unit_id))
        for i in range(n_packets))


def chunks(stream: bytes, chunk_bytes: int) -> list[bytes]:
    return [stream[i:i + chunk_bytes] for i in range(0, len(stream), chunk_bytes)]


def best_rate(run, n_packets: int) -> float:
    best_s = min(_timed(run) for _ in range(REPEATS))
    return n_packets / best_s


def _timed(run) -> float:
    start = time.perf_counter()
    run()
    return time.perf_counter() - start


def main() -> int:
    stream = make_stream(N_PACKETS)
    frame_bytes = len(stream) / N_PACKETS
    line_packets_per_s = LINE_BAUD / 10 / frame_bytes   # 8N1: 10 bits per byte
    rows = []
    for chunk_bytes in (4096, 65536):
        pieces = chunks(stream, chunk_bytes)

        def deframe_only(pieces=pieces):
            deframer = tinyos.Deframer()
            for piece in pieces:
                deframer.feed(piece)

        def full_decode(pieces=pieces):
            reader = TinyOsBaseStation("loop://")
            got = sum(len(reader.decode(piece)) for piece in pieces)
            assert got == N_PACKETS, (got, reader.counts)
            reader.close()

        for stage, run in (("deframe + CRC", deframe_only),
                           ("full decode (frame, AM, payload, range check)", full_decode)):
            rate = best_rate(run, N_PACKETS)
            rows.append({"stage": stage, "chunk_bytes": chunk_bytes,
                         "packets_per_s": round(rate),
                         "x_921600_baud_line": round(rate / line_packets_per_s, 1)})
    result = {
        "benchmark": "decode", "n_packets": N_PACKETS, "frame_bytes_mean": round(frame_bytes, 2),
        "line_921600_baud_packets_per_s": round(line_packets_per_s),
        "goal_packets_per_s": 100_000, "python": platform.python_version(),
        "numpy": np.__version__, "machine": platform.machine(), "rows": rows,
    }
    print(f"{N_PACKETS} packets, {frame_bytes:.1f} bytes/frame on average; a 921600-baud line "
          f"carries {line_packets_per_s:.0f} packets/s")
    print(f"{'stage':<48} {'chunk':>7} {'packets/s':>11} {'x line':>7}")
    for row in rows:
        print(f"{row['stage']:<48} {row['chunk_bytes']:>7} {row['packets_per_s']:>11,} "
              f"{row['x_921600_baud_line']:>7}")
    out = ROOT / "bench" / "results" / "decode.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The raw samples of one step as a compressed attachment, and the step's summary.

Encoding "npz/1": numpy's compressed .npz (zip + deflate) of three arrays, `t_s` (float64),
`table_rate_dps` (float64) and `codes` (int32, samples x channels). Any language with a zip and
.npy reader can decode it; numpy loads it without pickle.
"""
from __future__ import annotations

import hashlib
import io
import zipfile
from dataclasses import dataclass

import numpy as np

from app.services import Invalid

ENCODING = "npz/1"
INT32 = np.iinfo(np.int32)


@dataclass(frozen=True)
class Samples:
    t_s: np.ndarray             # float64, seconds
    table_rate_dps: np.ndarray  # float64
    codes: np.ndarray           # int32, shape (samples, channels)


def validate(t_s, table_rate_dps, codes, n_channels: int | None) -> Samples:
    """Arrays from the wire, checked: equal lengths, integer codes, finite times and rates."""
    try:
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        rate = np.asarray(table_rate_dps, dtype=np.float64).reshape(-1)
        raw = np.asarray(codes)
    except (TypeError, ValueError) as exc:
        raise Invalid(f"step samples: expected numeric arrays ({exc})") from None
    if raw.ndim != 2 or (raw.size and not np.issubdtype(raw.dtype, np.number)):
        raise Invalid(f"step codes: expected a list of rows of integer codes, got shape "
                      f"{raw.shape}")
    if not (len(t) == len(rate) == raw.shape[0]):
        raise Invalid(f"step samples: t_s ({len(t)}), table_rate_dps ({len(rate)}) and codes "
                      f"({raw.shape[0]} rows) must have one entry per sample")
    # Only rows carry a column count: a step with no accepted samples may arrive as (0, 0).
    if n_channels is not None and raw.shape[0] and raw.shape[1] != n_channels:
        raise Invalid(f"step codes: {raw.shape[1]} columns; the run header names "
                      f"{n_channels} channels")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(rate))):
        raise Invalid("step samples: t_s and table_rate_dps must be finite numbers")
    if raw.size and (not np.array_equal(raw, np.rint(raw)) or raw.min() < INT32.min
                     or raw.max() > INT32.max):
        raise Invalid("step codes: expected integer codes within the int32 range")
    # The declared channel count shapes an empty step (reshape(0, -1) is ambiguous and raises).
    columns = n_channels if n_channels is not None else raw.shape[1]
    return Samples(t, rate, raw.astype(np.int32).reshape(raw.shape[0], columns))


def content_sha256(commanded_rate_dps: float, samples: Samples) -> str:
    """Identity of a step's payload, so a re-sent step can be told from a different one."""
    digest = hashlib.sha256(np.float64(commanded_rate_dps).tobytes())
    for array in (samples.t_s, samples.table_rate_dps, samples.codes):
        digest.update(str(array.shape).encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def encode(samples: Samples) -> bytes:
    """The .npz that np.savez_compressed writes, at deflate level 1: its default, level 6,
    was a third of the server's time per stored step (bench/bench_ingest.py), for a file 16 %
    smaller (simulated quick-profile steps: 118 kB at level 1 against 99 kB per 408 kB raw)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
        for name, array in (("t_s", samples.t_s), ("table_rate_dps", samples.table_rate_dps),
                            ("codes", samples.codes)):
            with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(array), allow_pickle=False)
    return buffer.getvalue()


def decode(encoding: str, data: bytes) -> Samples:
    if encoding != ENCODING:
        raise ValueError(f"step samples encoded as {encoding!r}; this server reads {ENCODING!r}")
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        return Samples(npz["t_s"], npz["table_rate_dps"], npz["codes"])


def summarise(channel_names: list[str], samples: Samples) -> dict:
    """Per channel: mean and standard deviation of the codes, and their extremes."""
    codes = samples.codes.astype(np.float64)
    per_channel = {}
    if codes.size:  # every channel at once: a loop over columns was ~6 % of the ingest time
        n = codes.shape[0]
        mean = codes.mean(axis=0).tolist()
        std = codes.std(axis=0, ddof=1).tolist() if n > 1 else [None] * codes.shape[1]
        low, high = codes.min(axis=0).tolist(), codes.max(axis=0).tolist()
        for i, name in enumerate(channel_names[:codes.shape[1]]):
            per_channel[name] = {"mean_lsb": mean[i], "std_lsb": std[i],
                                 "min_lsb": int(low[i]), "max_lsb": int(high[i])}
    rate = samples.table_rate_dps
    return {"duration_s": float(samples.t_s[-1] - samples.t_s[0]) if len(rate) else 0.0,
            "table_rate_mean_dps": float(rate.mean()) if len(rate) else None,
            "channels": per_channel}

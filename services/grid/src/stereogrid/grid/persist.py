"""Grid checkpoints: one file, written atomically, checksummed; a damaged one is refused.

Layout: the magic line ``SGGRID 1\\n``, an 8-byte little-endian header length, a JSON header (spec,
scale, clamp, updates, the newest evidence's capture stamp, dtype, shape, payload length and the
SHA-256 of the payload), then the payload
(the int16 evidence, zlib-compressed). The file is written to a temporary name beside the target,
flushed and fsync'd, renamed over the target and the folder fsync'd, so a crash leaves either the
old file or the new one, never half of one. The grid node keeps the one before as `NAME.prev`
(`previous_path`), so a newest checkpoint damaged on disk still leaves a good one to load.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import struct
import zlib
from pathlib import Path

import numpy as np

from stereogrid.geometry.grid_spec import GridSpec
from stereogrid.grid.model import EVIDENCE_SCALE

MAGIC = b"SGGRID 1\n"
MAX_HEADER = 1 << 20


class CheckpointError(ValueError):
    """A checkpoint that is missing, truncated, damaged or of another format."""


def pack(header: dict, raw: bytes) -> bytes:
    """A checkpoint file's bytes: the magic, the header (with the payload's length and the
    checksums of the payload and of `raw` added) and `raw`, zlib-compressed. Every format
    (dense here, the sparse grid's in sparse.py) is framed this way."""
    payload = zlib.compress(raw, 1)
    header = {
        **header,
        "compression": "zlib",
        "payload_bytes": len(payload),
        "payload_sha256": hashlib.sha256(payload).hexdigest(),
        "raw_sha256": hashlib.sha256(raw).hexdigest(),
    }
    head = json.dumps(header, sort_keys=True).encode()
    return MAGIC + struct.pack("<Q", len(head)) + head + payload


def read_header(blob: bytes, where: str) -> tuple[dict, int]:
    """(the JSON header, where the payload starts); CheckpointError for a foreign or cut file."""
    if not blob.startswith(MAGIC):
        raise CheckpointError(f"{where}: not a stereogrid grid checkpoint (bad magic)")
    pos = len(MAGIC)
    if len(blob) < pos + 8:
        raise CheckpointError(f"{where}: truncated before its header length")
    (hlen,) = struct.unpack_from("<Q", blob, pos)
    pos += 8
    if hlen > MAX_HEADER or len(blob) < pos + hlen:
        raise CheckpointError(f"{where}: truncated or damaged header ({hlen} bytes claimed)")
    try:
        header = json.loads(blob[pos : pos + hlen])
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{where}: header is not valid JSON: {exc}") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"{where}: header is not a JSON object")
    return header, pos + hlen


def check_payload(blob: bytes, pos: int, header: dict, where: str) -> bytes:
    """The compressed payload after the header, its length and checksum as the header says."""
    payload = blob[pos:]
    if len(payload) != header.get("payload_bytes"):
        raise CheckpointError(
            f"{where}: payload is {len(payload)} bytes, header says {header.get('payload_bytes')} "
            "(truncated or appended to)"
        )
    if hashlib.sha256(payload).hexdigest() != header.get("payload_sha256"):
        raise CheckpointError(f"{where}: payload checksum does not match (the file is damaged)")
    return payload


def check_scale(header: dict, where: str) -> None:
    if header.get("evidence_scale") != EVIDENCE_SCALE:
        raise CheckpointError(
            f"{where}: evidence scale {header.get('evidence_scale')} differs from {EVIDENCE_SCALE}"
        )


def inflate(payload: bytes, header: dict, where: str, raw_bytes: int) -> bytes:
    """The payload decompressed: raw_bytes of it, matching the header's checksum."""
    try:
        raw = zlib.decompress(payload)
    except zlib.error as exc:
        raise CheckpointError(f"{where}: payload does not decompress: {exc}") from None
    if len(raw) != raw_bytes or hashlib.sha256(raw).hexdigest() != header.get("raw_sha256"):
        raise CheckpointError(f"{where}: evidence does not match its checksum")
    return raw


def encode_grid(grid) -> bytes:
    raw = np.ascontiguousarray(grid.data, dtype="<i2").tobytes()
    header = {
        "format": "stereogrid.grid",
        "version": 1,
        "spec": grid.spec.to_dict(),
        "evidence_scale": EVIDENCE_SCALE,
        "clamp": list(grid.clamp),
        "updates": int(grid.updates),
        "last_stamp_ns": int(getattr(grid, "last_stamp_ns", 0)),
        "dtype": "<i2",
        "shape": list(grid.data.shape),
    }
    return pack(header, raw)


def previous_path(path: str | Path) -> Path:
    """Where the checkpoint before the current one is kept (`grid.sggrid.prev`)."""
    path = Path(path)
    return path.with_name(f"{path.name}.prev")


def _keep_previous(path: Path, check=None) -> None:
    """The current checkpoint becomes the previous one, if it is sound (`check(bytes, where)`
    decodes it or raises CheckpointError; default the dense format's): a damaged file must not
    push out a good previous one. `path` itself stays in place until its successor replaces it."""
    if not path.exists():
        return
    try:
        (check or decode_grid)(path.read_bytes(), str(path))
    except CheckpointError:
        return
    prev = previous_path(path)
    staged = prev.with_name(f".{prev.name}.tmp-{os.getpid()}")
    try:
        try:
            os.link(path, staged)
        except OSError:  # a filesystem without hard links
            shutil.copyfile(path, staged)
        os.replace(staged, prev)
    finally:
        staged.unlink(missing_ok=True)


def write_atomic(path: str | Path, data: bytes, *, keep_previous: bool = False, check=None) -> Path:
    """data into path, all or nothing; with keep_previous the file it replaces (when sound) is
    kept as previous_path(path), for a load to fall back on when the newest is damaged."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if keep_previous:
            _keep_previous(path, check)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    return path


def save_grid(grid, path: str | Path, *, keep_previous: bool = False) -> Path:
    return write_atomic(path, encode_grid(grid), keep_previous=keep_previous)


def decode_grid(blob: bytes, where: str = "checkpoint"):
    """(header, evidence array) from checkpoint bytes, or CheckpointError saying what is wrong."""
    header, pos = read_header(blob, where)
    if header.get("format") != "stereogrid.grid" or header.get("version") != 1:
        raise CheckpointError(
            f"{where}: unknown format {header.get('format')!r} v{header.get('version')!r}"
        )
    payload = check_payload(blob, pos, header, where)
    try:
        spec = GridSpec.from_dict(header["spec"])
        shape = tuple(int(s) for s in header["shape"])
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{where}: bad spec or shape in header: {exc}") from None
    if shape != spec.dims or header.get("dtype") != "<i2":
        raise CheckpointError(
            f"{where}: shape {shape} / dtype {header.get('dtype')} do not fit the spec"
        )
    check_scale(header, where)
    raw = inflate(payload, header, where, spec.n_cells * 2)
    data = np.frombuffer(raw, dtype="<i2").reshape(shape).astype(np.int16)
    return header, spec, data


def read_grid(path: str | Path):
    """(header, spec, evidence array) of the checkpoint file at path; CheckpointError when it is
    missing, damaged or foreign. EvidenceGrid.load builds the grid from them."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    return decode_grid(path.read_bytes(), str(path))

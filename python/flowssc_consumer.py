#!/usr/bin/env python3
"""A consumer of a flowssc pipeline's output, in Python, over iceoryx2 shared memory.

It subscribes to the `flowssc/labels` service of a pipeline (its iceoryx2 prefix is the
pipeline's `transport.prefix`), reads every sample in place (zero-copy: the payload is a view
of the publisher's shared memory), validates it and prints one JSON line per frame:

    {"sequence": 0, "frame_id": 0, "scene": 8, "flags": ["CHECKSUM"], "shape": [64, 64, 8],
     "dtype": "U8", "payload_len": 32768, "fnv1a64": "...", "checksum_ok": true,
     "drop_reason": "none", "model_id": "...", "end_to_end_ms": 812.5}

This is how a planner or a visualiser plugs into the pipeline: copy `FrameHeaderV1` below,
open the service with the same type names, and read `sample.payload()` in place.

Usage: flowssc_consumer.py --prefix PREFIX [--frames N] [--timeout SECONDS] [--expect-rank R]
Exit status: 0 when every frame received was valid (and N frames arrived when --frames is
given), 1 otherwise. Requires `pip install iceoryx2==0.10.0`.
"""

import argparse
import ctypes
import json
import sys
import time

import iceoryx2 as iox2

STAGE_COUNT = 4
MAX_RANK = 6
MODEL_ID_LEN = 32
HEADER_VERSION = 1

# Bits of FrameHeaderV1.flags (shared/wire/src/header.rs, `flags`).
FLAGS = {
    "DEGRADED": 1 << 0,
    "CHECKSUM": 1 << 1,
    "REPLAYED": 1 << 2,
    "LAST": 1 << 3,
    "DROPPED": 1 << 4,
}
# DType codes (shared/wire/src/header.rs, `DType`).
DTYPES = {1: "U8", 2: "U16", 3: "F32"}
# DropReason codes (shared/wire/src/drop.rs), in code order.
DROP_REASONS = [
    "none",
    "source-read",
    "image-shape",
    "calibration",
    "coarse-input",
    "compute",
    "overload",
    "late",
    "transport",
    "restart",
    "write",
    "bad-header",
    "foreign-model",
    "poison",
]


class FrameHeaderV1(ctypes.Structure):
    """Mirror of `flowssc_wire::FrameHeader` (`#[repr(C)]`), field by field, same order."""

    _fields_ = [
        ("frame_id", ctypes.c_uint64),
        ("sequence", ctypes.c_uint64),
        ("ack_floor", ctypes.c_uint64),
        ("capture_ns", ctypes.c_uint64),
        ("stage_start_ns", ctypes.c_uint64 * STAGE_COUNT),
        ("stage_end_ns", ctypes.c_uint64 * STAGE_COUNT),
        ("checksum", ctypes.c_uint64),
        ("version", ctypes.c_uint32),
        ("scene", ctypes.c_uint32),
        ("dtype", ctypes.c_uint32),
        ("rank", ctypes.c_uint32),
        ("shape", ctypes.c_uint32 * MAX_RANK),
        ("flags", ctypes.c_uint32),
        ("drop_reason", ctypes.c_uint32),
        ("model_id", ctypes.c_uint8 * MODEL_ID_LEN),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; must equal the Rust `#[type_name(...)]`."""
        return "flowssc.FrameHeaderV1"


# The Rust side asserts the same: no padding, 8-byte aligned (header.rs, layout test).
assert ctypes.sizeof(FrameHeaderV1) == 184, ctypes.sizeof(FrameHeaderV1)
assert ctypes.alignment(FrameHeaderV1) == 8

# The payload is a dense `u8` slice with its natural alignment (1): flowssc asks for no larger
# payload alignment (wire `open_tensor_service`), and an opener may not ask for more than the
# service has.
SERVICE = "flowssc/labels"

FNV_OFFSET = 0xCBF29CE484222325
FNV_PRIME = 0x100000001B3
MASK64 = (1 << 64) - 1


def fnv1a64(data) -> int:
    """FNV-1a 64 of a bytes-like object (the wire checksum)."""
    h = FNV_OFFSET
    for b in bytes(data):
        h = ((h ^ b) * FNV_PRIME) & MASK64
    return h


def open_labels(prefix: str):
    """Node, subscriber and listener on the pipeline's output service (which must exist)."""
    config = iox2.config.default()
    config.global_cfg.prefix = iox2.FileName.new(prefix)
    node = (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new("flowssc-python-consumer"))
        .config(config)
        .create(iox2.ServiceType.Ipc)
    )
    name = iox2.ServiceName.new(SERVICE)
    service = (
        node.service_builder(name)
        .publish_subscribe(iox2.Slice[ctypes.c_uint8])
        .user_header(FrameHeaderV1)
        .open()
    )
    subscriber = service.subscriber_builder().create()
    events = node.service_builder(name).event().open()
    listener = events.listener_builder().create()
    return node, service, subscriber, events, listener


def open_when_ready(open_service, service: str, prefix: str, timeout: float):
    """`open_service()` retried until the pipeline has created the service (at most `timeout`
    seconds); prints the ready line and returns its result, or prints why and returns None."""
    give_up = time.monotonic() + timeout
    while True:
        try:
            opened = open_service()
            break
        except Exception as error:  # the pipeline has not created the service yet
            if time.monotonic() > give_up:
                print(f"cannot open {service} of prefix {prefix!r}: {error!r}", file=sys.stderr)
                return None
            time.sleep(0.05)
    print(json.dumps({"ready": True, "service": service, "prefix": prefix}), flush=True)
    return opened


def describe(header: FrameHeaderV1, payload, expect_rank: int) -> dict:
    """The frame as a dict, with `errors` listing every violated rule."""
    errors = []
    names = [n for n, bit in FLAGS.items() if header.flags & bit]
    dims = list(header.shape[: min(header.rank, MAX_RANK)])
    count = 1
    for d in dims:
        count *= d
    data = payload.as_memory_view() if payload.len() else b""
    record = {
        "sequence": header.sequence,
        "frame_id": header.frame_id,
        "scene": header.scene,
        "flags": names,
        "shape": dims,
        "dtype": DTYPES.get(header.dtype, f"unknown({header.dtype})"),
        "payload_len": payload.len(),
        "fnv1a64": f"{fnv1a64(data):016x}",
        "checksum_ok": None,
        "drop_reason": DROP_REASONS[header.drop_reason]
        if header.drop_reason < len(DROP_REASONS)
        else f"unknown({header.drop_reason})",
        "model_id": bytes(header.model_id).hex(),
        "end_to_end_ms": None,
    }
    if header.version != HEADER_VERSION:
        errors.append(f"header version {header.version}, expected {HEADER_VERSION}")
    if header.flags & FLAGS["DROPPED"]:
        # A tombstone: no payload, shape [0] (rank 1), a reason, no checksum.
        if payload.len() != 0:
            errors.append(f"tombstone with {payload.len()} payload bytes")
        if dims != [0]:
            errors.append(f"tombstone of shape {dims}, expected [0]")
        if header.drop_reason == 0:
            errors.append("tombstone without a drop reason")
    else:
        if header.rank != expect_rank:
            errors.append(f"rank {header.rank}, expected {expect_rank}")
        if header.dtype != 1:
            errors.append(f"dtype {record['dtype']}, expected U8")
        if count != payload.len():
            errors.append(f"shape {dims} = {count} elements, payload has {payload.len()}")
        if header.drop_reason != 0:
            errors.append(f"drop reason {record['drop_reason']} on a frame not DROPPED")
        if header.flags & FLAGS["CHECKSUM"]:
            ok = fnv1a64(data) == header.checksum
            record["checksum_ok"] = ok
            if not ok:
                errors.append(
                    f"checksum {record['fnv1a64']}, header says {header.checksum:016x}"
                )
    if header.capture_ns:
        record["end_to_end_ms"] = round((time.time_ns() - header.capture_ns) / 1e6, 3)
    record["errors"] = errors
    return record


class _Bytes:
    """A payload stand-in for the self-test (the `Slice` interface `describe` uses)."""

    def __init__(self, data: bytes):
        self._data = (ctypes.c_uint8 * max(len(data), 1)).from_buffer_copy(data or b"\0")
        self._len = len(data)

    def len(self) -> int:
        return self._len

    def as_memory_view(self) -> memoryview:
        return memoryview(self._data)[: self._len]


def self_test() -> int:
    """Checks `describe` on fabricated frames: a grid, a corrupted grid, tombstones."""
    assert fnv1a64(b"") == 0xCBF29CE484222325
    assert fnv1a64(b"foobar") == 0x85944171F73967E8
    grid = FrameHeaderV1(version=HEADER_VERSION, dtype=1, rank=3, sequence=5, frame_id=7)
    grid.shape[0], grid.shape[1], grid.shape[2] = 2, 3, 4
    data = bytes(range(24))
    grid.flags = FLAGS["CHECKSUM"]
    grid.checksum = fnv1a64(data)
    record = describe(grid, _Bytes(data), 3)
    assert record["errors"] == [] and record["checksum_ok"] is True, record
    assert record["flags"] == ["CHECKSUM"] and record["shape"] == [2, 3, 4], record
    corrupt = describe(grid, _Bytes(bytes(23) + b"x"), 3)
    assert corrupt["checksum_ok"] is False and corrupt["errors"], corrupt
    assert describe(grid, _Bytes(data), 1)["errors"], "rank is checked"
    tomb = FrameHeaderV1(version=HEADER_VERSION, dtype=1, rank=1, flags=FLAGS["DROPPED"], drop_reason=2)
    record = describe(tomb, _Bytes(b""), 3)
    assert record["errors"] == [] and record["drop_reason"] == "image-shape", record
    assert record["flags"] == ["DROPPED"], record
    tomb.drop_reason = 0
    assert describe(tomb, _Bytes(b""), 3)["errors"], "a tombstone needs a reason"
    tomb.drop_reason, tomb.rank = 2, 0
    assert describe(tomb, _Bytes(b""), 3)["errors"], "a tombstone has shape [0]"
    print(json.dumps({"self_test": "passed"}), flush=True)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--self-test", action="store_true", help="check the validation and exit")
    parser.add_argument("--prefix", help="the pipeline's transport.prefix")
    parser.add_argument("--frames", type=int, default=0, help="stop after N frames (0: never)")
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds without a frame")
    parser.add_argument("--open-timeout", type=float, default=60.0, help="seconds to wait for the service")
    parser.add_argument("--expect-rank", type=int, default=3, help="rank of a label grid")
    args = parser.parse_args()
    if args.self_test:
        return self_test()
    if not args.prefix:
        parser.error("--prefix is required")

    opened = open_when_ready(lambda: open_labels(args.prefix), SERVICE, args.prefix, args.open_timeout)
    if opened is None:
        return 1
    node, service, subscriber, events, listener = opened

    waitset = iox2.WaitSetBuilder.new().create(iox2.ServiceType.Ipc)
    guard = waitset.attach_notification(listener)
    received = 0
    valid = True
    last_frame = time.monotonic()
    while args.frames == 0 or received < args.frames:
        # Blocking wait on the event service (no busy polling), bounded so --timeout works.
        _, result = waitset.wait_and_process_with_timeout(iox2.Duration.from_millis(500))
        if result in (iox2.WaitSetRunResult.Interrupt, iox2.WaitSetRunResult.TerminationRequest):
            break
        listener.try_wait()  # consume the notifications (every pending one)
        while True:
            sample = subscriber.receive()
            if sample is None:
                break
            header = sample.user_header().contents
            record = describe(header, sample.payload(), args.expect_rank)
            sample.delete()
            valid &= not record["errors"]
            received += 1
            last_frame = time.monotonic()
            print(json.dumps(record), flush=True)
        if time.monotonic() - last_frame > args.timeout:
            print(f"no frame for {args.timeout} s", file=sys.stderr)
            break
    del guard
    print(json.dumps({"done": True, "frames": received, "valid": valid}), flush=True)
    return 0 if valid and (args.frames == 0 or received >= args.frames) else 1


if __name__ == "__main__":
    sys.exit(main())

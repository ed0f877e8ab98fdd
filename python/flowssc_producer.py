#!/usr/bin/env python3
"""A camera producer for a flowssc pipeline, in Python, over iceoryx2 shared memory.

It publishes camera frames into the `flowssc/camera` service of a running pipeline whose
source is `kind = "service"` (docs/deployment.md, "External producers"): each frame is loaned
in shared memory, the u8 RGB image (rows top to bottom, interleaved, the size of the pipeline's
`source.camera`) written into it, the header filled, the sample sent and the pipeline's ingest
woken. Frames are numbered from `--start` up by one, so ingest can count the ones it never saw.

    flowssc_producer.py --config config/pipeline-service.toml --images DIR --rate-hz 10

`--images` holds `*.ppm` (binary P6) or `*.rgb` (raw bytes) files of the camera's size, sent in
name order. This is how a camera driver written in Python plugs in: call `CameraProducer.send`
with each image (any bytes-like object of `height * width * 3` bytes).

Against a dataset-mode pipeline (`mode = "dataset"`) it is lossless, as the Rust crate is:
frames are numbered from 0 (frame id n is sequence number n), `send` waits until fewer than
`flow.window` frames are unfinished (the acknowledgements on `flowssc/progress`), a copy of each
frame is kept until it is acknowledged and every kept frame is sent again when the supervisor
announces a restarted stage (event REPLAY on `flowssc/control`) or nothing finished for
`flow.replay-after`; `finish` waits for the last one.

Prints one JSON line when connected and one at the end. Exit status: 0 when every frame was
sent (dataset mode: and finished), 1 otherwise. Requires `pip install iceoryx2==0.10.0`.
"""

import argparse
import collections
import ctypes
import json
import sys
import time
import tomllib
from pathlib import Path

import iceoryx2 as iox2

from flowssc_consumer import FLAGS, HEADER_VERSION, FrameHeaderV1, fnv1a64, open_when_ready

SERVICE = "flowssc/camera"
PROGRESS = "flowssc/progress"
CONTROL = "flowssc/control"
REPLAY_EVENT = 1  # flowssc_wire::control_event::REPLAY
DTYPE_U8 = 1


class FrameDoneV1(ctypes.Structure):
    """Mirror of `flowssc_wire::FrameDone` (`#[repr(C)]`): the last stage's acknowledgement."""

    _fields_ = [
        ("sequence", ctypes.c_uint64),
        ("frame_id", ctypes.c_uint64),
        ("flags", ctypes.c_uint32),
        ("drop_reason", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; must equal the Rust `#[type_name(...)]`."""
        return "flowssc.FrameDoneV1"


assert ctypes.sizeof(FrameDoneV1) == 24


def read_pipeline(config: Path) -> dict:
    """The prefix, camera size and checksum rule of a pipeline config (its `source.camera`)."""
    with open(config, "rb") as f:
        pipeline = tomllib.load(f)
    source = pipeline.get("source", {})
    if source.get("kind") != "service":
        raise SystemExit(f"{config}: source.kind: expected \"service\", found {source.get('kind')!r}")
    camera_path = Path(source["camera"])
    with open(camera_path, "rb") as f:
        camera = tomllib.load(f)
    flow = pipeline.get("flow", {})
    return {
        "prefix": pipeline.get("transport", {}).get("prefix", "flowssc_"),
        "width": int(camera["width"]),
        "height": int(camera["height"]),
        "checksum": bool(flow.get("checksum", False)),
        "dataset": pipeline.get("mode") == "dataset",
        "window": int(flow.get("window", 4)),
        "replay_after": parse_seconds(flow.get("replay-after", "30s")),
    }


def parse_seconds(text: str) -> float:
    """Seconds of a humantime duration as the configs write them (`30s`, `500ms`, `2m`)."""
    units = {"ms": 1e-3, "s": 1.0, "m": 60.0, "h": 3600.0}
    for unit in ("ms", "s", "m", "h"):
        if text.endswith(unit) and text[: -len(unit)].replace(".", "", 1).isdigit():
            return float(text[: -len(unit)]) * units[unit]
    raise ValueError(f"flow.replay-after: expected a duration such as 30s, found {text!r}")


class Credits:
    """Dataset mode: the pipeline's acknowledgements, the frames in flight and their re-sending."""

    def __init__(self, node, window: int, replay_after: float):
        self.window, self.replay_after = max(1, window), replay_after
        progress = node.service_builder(iox2.ServiceName.new(PROGRESS))
        self.progress = progress.publish_subscribe(FrameDoneV1).open().subscriber_builder().create()
        self.progress_wake = (
            node.service_builder(iox2.ServiceName.new(PROGRESS)).event().open().listener_builder().create()
        )
        self.control = node.service_builder(iox2.ServiceName.new(CONTROL)).event().open().listener_builder().create()
        self.acked = 0
        self.in_flight = collections.deque()  # (frame id, image bytes, capture_ns, last)
        self.last_progress = time.monotonic()
        self.replays = 0

    def poll(self, producer: "CameraProducer") -> None:
        """Reads acknowledgements and control events; re-sends after a restart or a stall."""
        acked = self.acked
        while True:
            sample = self.progress.receive()
            if sample is None:
                break
            acked = max(acked, sample.payload().contents.sequence + 1)
            sample.delete()  # a subscriber may borrow one message at a time
        if acked > self.acked:
            self.acked, self.last_progress = acked, time.monotonic()
            while self.in_flight and self.in_flight[0][0] < acked:
                self.in_flight.popleft()
        restarted = any(event.id.as_value == REPLAY_EVENT for event in self.control.try_wait())
        stalled = time.monotonic() - self.last_progress > self.replay_after
        if self.in_flight and (restarted or stalled):
            for frame_id, image, capture_ns, last in self.in_flight:
                producer.publish(frame_id, image, capture_ns, last, replayed=True)
            self.replays += 1
            self.last_progress = time.monotonic()

    def wait(self, producer: "CameraProducer", done, timeout: float) -> bool:
        """Polls until `done(acked)` (True) or `timeout` seconds passed (False)."""
        give_up = time.monotonic() + timeout
        while True:
            self.poll(producer)
            if done(self.acked):
                return True
            left = give_up - time.monotonic()
            if left <= 0:
                return False
            self.progress_wake.timed_wait(iox2.Duration.from_millis(int(min(left, 0.02) * 1000) + 1))


class CameraProducer:
    """A publisher of camera frames into a pipeline's camera service (which must exist)."""

    def __init__(self, prefix: str, width: int, height: int, checksum: bool, start: int = 0,
                 dataset: bool = False, window: int = 4, replay_after: float = 30.0, timeout: float = 120.0):
        self.width, self.height, self.checksum, self.timeout = width, height, checksum, timeout
        self.frame_len = width * height * 3
        self.next_frame = start
        config = iox2.config.default()
        config.global_cfg.prefix = iox2.FileName.new(prefix)
        self.node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new("flowssc-python-producer"))
            .config(config)
            .create(iox2.ServiceType.Ipc)
        )
        name = iox2.ServiceName.new(SERVICE)
        self.service = (
            self.node.service_builder(name)
            .publish_subscribe(iox2.Slice[ctypes.c_uint8])
            .user_header(FrameHeaderV1)
            .open()
        )
        self.publisher = self.service.publisher_builder().initial_max_slice_len(self.frame_len).create()
        self.events = self.node.service_builder(name).event().open()
        self.notifier = self.events.notifier_builder().create()
        self.credits = Credits(self.node, window, replay_after) if dataset else None

    def send(self, rgb, capture_ns: int = 0, last: bool = False) -> int:
        """Sends one image (`height * width * 3` bytes); returns its frame id. Dataset mode:
        first waits for credit (TimeoutError after the producer's `timeout`)."""
        data = memoryview(rgb).cast("B")
        if len(data) != self.frame_len:
            raise ValueError(f"image of {len(data)} bytes, expected {self.frame_len} ({self.width}x{self.height} RGB)")
        image = rgb if isinstance(rgb, bytes) else data.tobytes()
        frame = self.next_frame
        if self.credits is not None:
            window = self.credits.window
            if not self.credits.wait(self, lambda acked: frame < acked + window, self.timeout):
                raise TimeoutError(f"frame {frame}: no credit within {self.timeout} s (finished: {self.credits.acked})")
            self.credits.in_flight.append((frame, image, capture_ns, last))
        self.publish(frame, image, capture_ns, last)
        self.next_frame += 1
        return frame

    def finish(self) -> bool:
        """Dataset mode: waits until the pipeline finished every frame sent (at most the
        producer's `timeout`); live mode: True at once."""
        if self.credits is None:
            return True
        end = self.next_frame
        return self.credits.wait(self, lambda acked: acked >= end, self.timeout)

    def publish(self, frame_id: int, image: bytes, capture_ns: int, last: bool, replayed: bool = False) -> None:
        """Loans, fills and sends one frame, and wakes the pipeline's ingest."""
        data = memoryview(image)
        sample = self.publisher.loan_slice_uninit(self.frame_len)
        ctypes.memmove(sample.payload_ptr, image, self.frame_len)
        header = sample.user_header().contents
        ctypes.memset(ctypes.addressof(header), 0, ctypes.sizeof(FrameHeaderV1))
        header.version = HEADER_VERSION
        header.frame_id = frame_id
        header.capture_ns = capture_ns
        header.dtype = DTYPE_U8
        header.rank = 3
        header.shape[0], header.shape[1], header.shape[2] = self.height, self.width, 3
        if last:
            header.flags |= FLAGS["LAST"]
        if replayed:
            header.flags |= FLAGS["REPLAYED"]
        if self.checksum:
            header.flags |= FLAGS["CHECKSUM"]
            header.checksum = fnv1a64(data)
        sample.assume_init().send()
        self.notifier.notify()  # wake the pipeline's ingest


def read_image(path: Path, frame_len: int) -> bytes:
    """The RGB bytes of a binary PPM (P6, maxval 255) or a raw `.rgb` file."""
    data = path.read_bytes()
    if path.suffix == ".ppm":
        fields, pos = [], 0
        while len(fields) < 4:
            while data[pos : pos + 1].isspace():
                pos += 1
            if data[pos : pos + 1] == b"#":
                pos = data.index(b"\n", pos)
                continue
            end = pos
            while not data[end : end + 1].isspace():
                end += 1
            fields.append(data[pos:end])
            pos = end
        if fields[0] != b"P6" or fields[3] != b"255":
            raise ValueError(f"{path}: expected a binary PPM (P6, maxval 255)")
        data = data[pos + 1 :]
    if len(data) != frame_len:
        raise ValueError(f"{path}: {len(data)} bytes of RGB, expected {frame_len}")
    return data


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--config", required=True, type=Path, help="the running pipeline's config")
    parser.add_argument("--images", required=True, type=Path, help="folder of *.ppm / *.rgb frames")
    parser.add_argument("--rate-hz", type=float, default=10.0, help="frames per second")
    parser.add_argument("--frames", type=int, default=0, help="frames to send (0: each image once)")
    parser.add_argument("--loop", action="store_true", help="start again after the last image")
    parser.add_argument("--last", action="store_true", help="mark the final frame LAST (the run ends)")
    parser.add_argument("--start", type=int, default=0, help="the first frame id")
    parser.add_argument("--open-timeout", type=float, default=60.0, help="seconds to wait for the pipeline")
    parser.add_argument("--credit-timeout", type=float, default=120.0, help="dataset mode: seconds to wait for credit")
    args = parser.parse_args()
    if not args.rate_hz >= 0:
        parser.error("--rate-hz must be >= 0 (0: as fast as the pipeline takes them)")

    pipeline = read_pipeline(args.config)
    images = sorted(p for p in args.images.iterdir() if p.suffix in (".ppm", ".rgb"))
    if not images:
        print(f"{args.images}: no *.ppm or *.rgb", file=sys.stderr)
        return 1
    frame_len = pipeline["width"] * pipeline["height"] * 3
    total = args.frames or (None if args.loop else len(images))
    if total is not None and not args.loop:
        total = min(total, len(images))

    producer = open_when_ready(
        lambda: CameraProducer(
            pipeline["prefix"], pipeline["width"], pipeline["height"], pipeline["checksum"], args.start,
            pipeline["dataset"], pipeline["window"], pipeline["replay_after"], args.credit_timeout,
        ),
        SERVICE,
        pipeline["prefix"],
        args.open_timeout,
    )
    if producer is None:
        return 1

    period = 1.0 / args.rate_hz if args.rate_hz > 0 else 0.0
    due = time.monotonic()
    sent = 0
    while total is None or sent < total:
        # Dataset mode: frame id n is image n, also for a producer resumed at --start.
        first = args.start if pipeline["dataset"] else 0
        image = read_image(images[(first + sent) % len(images)], frame_len)
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        due += period
        last = args.last and total is not None and sent + 1 == total
        producer.send(image, time.time_ns(), last)
        sent += 1
    finished = producer.finish()
    replays = producer.credits.replays if producer.credits is not None else 0
    print(json.dumps({"done": finished, "sent": sent, "replays": replays}), flush=True)
    return 0 if finished else 1


if __name__ == "__main__":
    sys.exit(main())

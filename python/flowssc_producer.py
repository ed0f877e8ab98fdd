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

Prints one JSON line when connected and one at the end. Exit status: 0 when every frame was
sent, 1 otherwise. Requires `pip install iceoryx2==0.10.0`.
"""

import argparse
import ctypes
import json
import sys
import time
import tomllib
from pathlib import Path

import iceoryx2 as iox2

from flowssc_consumer import FLAGS, HEADER_VERSION, FrameHeaderV1, fnv1a64, open_when_ready

SERVICE = "flowssc/camera"
DTYPE_U8 = 1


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
    return {
        "prefix": pipeline.get("transport", {}).get("prefix", "flowssc_"),
        "width": int(camera["width"]),
        "height": int(camera["height"]),
        "checksum": bool(pipeline.get("flow", {}).get("checksum", False)),
    }


class CameraProducer:
    """A publisher of camera frames into a pipeline's camera service (which must exist)."""

    def __init__(self, prefix: str, width: int, height: int, checksum: bool, start: int = 0):
        self.width, self.height, self.checksum = width, height, checksum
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

    def send(self, rgb, capture_ns: int = 0, last: bool = False) -> int:
        """Sends one image (`height * width * 3` bytes); returns its frame id."""
        data = memoryview(rgb).cast("B")
        if len(data) != self.frame_len:
            raise ValueError(f"image of {len(data)} bytes, expected {self.frame_len} ({self.width}x{self.height} RGB)")
        sample = self.publisher.loan_slice_uninit(self.frame_len)
        ctypes.memmove(sample.payload_ptr, rgb if isinstance(rgb, bytes) else data.tobytes(), self.frame_len)
        header = sample.user_header().contents
        ctypes.memset(ctypes.addressof(header), 0, ctypes.sizeof(FrameHeaderV1))
        header.version = HEADER_VERSION
        header.frame_id = self.next_frame
        header.capture_ns = capture_ns
        header.dtype = DTYPE_U8
        header.rank = 3
        header.shape[0], header.shape[1], header.shape[2] = self.height, self.width, 3
        if last:
            header.flags |= FLAGS["LAST"]
        if self.checksum:
            header.flags |= FLAGS["CHECKSUM"]
            header.checksum = fnv1a64(data)
        sample.assume_init().send()
        self.notifier.notify()  # wake the pipeline's ingest
        frame = self.next_frame
        self.next_frame += 1
        return frame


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
    args = parser.parse_args()
    if not args.rate_hz > 0:
        parser.error("--rate-hz must be > 0")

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
        lambda: CameraProducer(pipeline["prefix"], pipeline["width"], pipeline["height"], pipeline["checksum"], args.start),
        SERVICE,
        pipeline["prefix"],
        args.open_timeout,
    )
    if producer is None:
        return 1

    period = 1.0 / args.rate_hz
    due = time.monotonic()
    sent = 0
    while total is None or sent < total:
        image = read_image(images[sent % len(images)], frame_len)
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        due += period
        last = args.last and total is not None and sent + 1 == total
        producer.send(image, time.time_ns(), last)
        sent += 1
    print(json.dumps({"done": True, "sent": sent}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

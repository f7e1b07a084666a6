"""A drop-in for LeRobot's streaming video encoder that skips its per-frame PIL round trip.

LeRobot 0.6.1's camera encoder thread turns every RGB frame into a PIL image and then into an
``av.VideoFrame`` (``Image.fromarray`` + ``VideoFrame.from_image``); on a 640x480 frame that
costs several times the h264 encoding itself. :class:`FrameEncoder` keeps LeRobot's interface
(``start_episode`` / ``feed_frame`` / ``finish_episode``, the same result tuples) and the
same output: the same codec, pixel format, GOP, CRF, preset and thread options (taken from the
same ``RGBEncoderConfig.get_codec_options``), the same pts / time base, and the same running
image statistics (``RunningQuantileStats`` over ``auto_downsample_height_width``, its histogram
counted per pixel level: :class:`Uint8Stats`). The other change is
``VideoFrame.from_ndarray(frame, format="rgb24")``, which wraps the same RGB bytes without
PIL, so the encoder receives identical pixels and writes the same stream
(``tests/sources/test_video_encode.py`` compares the decoded frames and the stats with
LeRobot's own encoder).

Two more differences, both in the plumbing: ``feed_frame`` blocks while the camera's queue is
full (LeRobot drops the frame instead, which a converter must never do) and does not copy the
array (the converter hands over freshly decoded frames it never touches again).
Depth cameras keep LeRobot's own thread.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import tempfile
import threading
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
from lerobot.datasets.compute_stats import RunningQuantileStats, auto_downsample_height_width
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.video_utils import StreamingVideoEncoder, _CameraEncoderThread

log = logging.getLogger(__name__)
_LEVELS = np.arange(256, dtype=np.float32)


class Uint8Stats(RunningQuantileStats):
    """LeRobot's ``RunningQuantileStats`` (the same keys, dtypes and quantile rule) for uint8
    pixels, kept as exact per-channel counts of the 256 levels.

    LeRobot updates float32 running means, min/max and a 5000-bin histogram per frame (an
    ``np.histogram`` sort and three strided reductions: most of its encoder thread's time
    after the PIL round trip). Pixels take only 256 values, so one ``np.bincount`` per frame
    holds everything: at the end the mean and mean of squares come from exact integer sums,
    min/max from the levels present, and the histogram is LeRobot's 5000 bins over the final
    min..max filled with the level counts, read by LeRobot's own quantile code. The results
    agree with LeRobot's to float32 rounding for mean/std and exactly for min/max; quantiles
    differ by under one 5000th of the range (LeRobot re-bins its histogram by bin centres
    whenever min or max grows; this one is binned once)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._levels: np.ndarray | None = None  # (channels, 256) counts

    def update(self, batch: np.ndarray) -> None:
        batch = batch.reshape(-1, batch.shape[-1])
        if batch.dtype != np.uint8 or (self._count and self._levels is None):
            return super().update(batch)
        chans = batch.shape[1]
        if self._levels is not None and self._levels.shape[0] != chans:
            raise ValueError("The length of new vectors does not match the initialized "
                             "vector length.")
        keys = batch.astype(np.intp) + 256 * np.arange(chans)
        counts = np.bincount(keys.ravel(), minlength=256 * chans).reshape(chans, 256)
        self._levels = counts if self._levels is None else self._levels + counts
        self._count += batch.shape[0]

    def get_statistics(self) -> dict[str, np.ndarray]:
        if self._levels is not None and self._count >= 2:
            self._from_levels()
        return super().get_statistics()

    def _from_levels(self) -> None:
        levels, n = self._levels, self._count
        v = np.arange(256, dtype=np.int64)
        self._mean = ((levels @ v) / n).astype(np.float32)
        self._mean_of_squares = ((levels @ (v * v)) / n).astype(np.float32)
        present = levels > 0
        self._min = np.argmax(present, axis=1).astype(np.float32)
        self._max = (255 - np.argmax(present[:, ::-1], axis=1)).astype(np.float32)
        self._bin_edges, self._histograms = [], []
        for c in range(levels.shape[0]):
            edges = np.linspace(self._min[c] - 1e-10, self._max[c] + 1e-10,
                                self._num_quantile_bins + 1)
            hist, _ = np.histogram(_LEVELS, bins=edges, weights=levels[c])
            self._bin_edges.append(edges)
            self._histograms.append(hist.astype(np.float64))


def _as_hwc_uint8(frame: np.ndarray) -> np.ndarray:
    """LeRobot's own input rules: CHW -> HWC, float [0, 1] -> uint8."""
    if frame.ndim == 3 and frame.shape[0] in (1, 3) and frame.shape[-1] not in (1, 3):
        frame = frame.transpose(1, 2, 0)
    if frame.dtype != np.uint8:
        frame = (frame * 255).astype(np.uint8)
    return np.ascontiguousarray(frame)


class _RGBThread(_CameraEncoderThread):
    """One camera's encoder for one episode; frames come through ``frame_queue``."""

    def _open(self, frame: np.ndarray):
        height, width = frame.shape[:2]
        Path(self.video_path).parent.mkdir(parents=True, exist_ok=True)
        container = av.open(str(self.video_path), "w")
        stream = container.add_stream(
            self.video_encoder.vcodec, self.fps,
            options=self.video_encoder.get_codec_options(self.encoder_threads, as_strings=True))
        stream.pix_fmt = self.video_encoder.pix_fmt
        stream.width, stream.height = width, height
        stream.time_base = Fraction(1, self.fps)
        return container, stream

    def _next(self):
        """The next frame, ``None`` at the end (sentinel, or stop requested while idle)."""
        while True:
            try:
                return self.frame_queue.get(timeout=1)
            except queue.Empty:
                if self.stop_event.is_set():
                    return None

    def run(self) -> None:
        container, stream, count = None, None, 0
        stats = Uint8Stats()
        try:
            while (frame := self._next()) is not None:
                frame = _as_hwc_uint8(frame)
                if container is None:
                    container, stream = self._open(frame)
                vf = av.VideoFrame.from_ndarray(frame, format="rgb24")
                vf.pts, vf.time_base = count, Fraction(1, self.fps)
                container.mux(stream.encode(vf))
                small = auto_downsample_height_width(frame.transpose(2, 0, 1))
                stats.update(small.transpose(1, 2, 0).reshape(-1, small.shape[0]))
                count += 1
            if stream is not None:
                container.mux(stream.encode())
                container.close()
            self.result_queue.put(("ok", stats.get_statistics() if count >= 2 else None))
        except Exception as err:  # noqa: BLE001 - reported to finish_episode / feed_frame, as LeRobot does
            log.error("encoder thread %s: %s", self.video_path, err)
            if container is not None:
                with contextlib.suppress(Exception):
                    container.close()
            self.result_queue.put(("error", f"{self.video_path}: {err}"))


class FrameEncoder(StreamingVideoEncoder):
    """LeRobot's :class:`StreamingVideoEncoder` with :class:`_RGBThread` for RGB cameras and
    a blocking, copy-free ``feed_frame``."""

    def start_episode(self, video_keys: list[str], temp_dir: Path,
                      depth_video_keys: list[str] | None = None) -> None:
        if self._episode_active:
            self.cancel_episode()
        self._dropped_frames.clear()
        depth = set(depth_video_keys or [])
        for key in video_keys:
            frames: queue.Queue = queue.Queue(maxsize=self.queue_maxsize)
            result: queue.Queue = queue.Queue(maxsize=1)
            stop = threading.Event()
            path = Path(tempfile.mkdtemp(dir=temp_dir)) / f"{key.replace('/', '_')}_streaming.mp4"
            cls = _CameraEncoderThread if key in depth else _RGBThread
            thread = cls(video_path=path, fps=self.fps,
                         video_encoder=self._depth_encoder if key in depth else self._rgb_encoder,
                         frame_queue=frames, result_queue=result, stop_event=stop,
                         encoder_threads=self._encoder_threads)
            thread.start()
            self._frame_queues[key], self._result_queues[key] = frames, result
            self._threads[key], self._stop_events[key] = thread, stop
            self._video_paths[key] = path
        self._episode_active = True

    def feed_frame(self, video_key: str, image: np.ndarray) -> None:
        if not self._episode_active:
            raise RuntimeError("No active episode. Call start_episode() first.")
        thread = self._threads[video_key]
        while True:
            if not thread.is_alive():
                with contextlib.suppress(queue.Empty):
                    status, msg = self._result_queues[video_key].get_nowait()
                    if status == "error":
                        raise RuntimeError(f"Encoder thread for {video_key} crashed: {msg}")
                raise RuntimeError(f"Encoder thread for {video_key} is not alive")
            try:
                self._frame_queues[video_key].put(image, timeout=0.5)
                return
            except queue.Full:
                continue  # back-pressure: wait for the encoder, never drop a frame


class ConvertedDataset(LeRobotDataset):
    """``LeRobotDataset`` whose streaming encoder is :class:`FrameEncoder` (used only to
    write; the result is read back with the plain ``LeRobotDataset``)."""

    @staticmethod
    def _build_streaming_encoder(fps, rgb_encoder, depth_encoder, encoder_queue_maxsize,
                                 encoder_threads) -> StreamingVideoEncoder:
        return FrameEncoder(fps=fps, rgb_encoder=rgb_encoder, depth_encoder=depth_encoder,
                            queue_maxsize=encoder_queue_maxsize,
                            encoder_threads=encoder_threads)

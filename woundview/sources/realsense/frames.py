"""From librealsense's frames to RGBDFrame: filters, alignment and colour conversion (:class:`_FrameMaker`), and
the pairing of the lone depth and colour frames a syncer hands out at the start (:class:`_Pairer`)."""

from __future__ import annotations

import logging

import numpy as np

from ...errors import CaptureError
from ...types import RGBDFrame

log = logging.getLogger(__package__)  # the package's one logger, "woundview.sources.realsense"


def _same_camera(rs, depth_profile, color_profile) -> bool:
    """True when depth already lies in the colour camera (same intrinsics, identity extrinsics)."""
    a = depth_profile.as_video_stream_profile().get_intrinsics()
    b = color_profile.as_video_stream_profile().get_intrinsics()
    same_K = (a.width, a.height) == (b.width, b.height) and all(
        abs(x - y) < 1e-6 for x, y in ((a.fx, b.fx), (a.fy, b.fy), (a.ppx, b.ppx), (a.ppy, b.ppy))
    )
    try:
        e = depth_profile.get_extrinsics_to(color_profile)
    except RuntimeError:
        return False
    identity = np.allclose(np.asarray(e.rotation), np.eye(3).reshape(-1), atol=1e-9) and np.allclose(
        np.asarray(e.translation), 0.0, atol=1e-9
    )
    return same_K and identity


_COLOR_CONVERSIONS = {
    "rgb8": None,
    "bgr8": "COLOR_BGR2RGB",
    "rgba8": "COLOR_RGBA2RGB",
    "bgra8": "COLOR_BGRA2RGB",
    "yuyv": "COLOR_YUV2RGB_YUYV",
}


class _FrameMaker:
    """Filters, aligns and converts real ``rs.frameset`` objects into RGBDFrame."""

    def __init__(self, rs, depth_profile, color_profile, depth_scale_m: float, *, filters: bool, where: str) -> None:
        self.rs = rs
        self.where = where
        self.depth_scale = np.float32(depth_scale_m)
        self.filters = []
        if filters:
            self.filters = [
                rs.disparity_transform(True),
                rs.spatial_filter(),
                rs.temporal_filter(),
                rs.disparity_transform(False),
                rs.hole_filling_filter(),
            ]
        self._checked = False
        self.align = None if _same_camera(rs, depth_profile, color_profile) else rs.align(rs.stream.color)
        fmt = color_profile.format().name
        if fmt not in _COLOR_CONVERSIONS:
            raise CaptureError(
                f"{where}: colour stream format {fmt} is not supported "
                f"(expected one of {', '.join(_COLOR_CONVERSIONS)})"
            )
        self.color_conversion = _COLOR_CONVERSIONS[fmt]

    def _check_disparity(self, depth_frame) -> None:
        """Drop the spatial filter when depth cannot become disparity (no stereo baseline known)."""
        rs = self.rs
        if self.filters[0].process(depth_frame).get_profile().format() == rs.format.disparity32:
            return
        log.warning(
            "%s: the depth stream has no stereo baseline, so depth cannot be turned into disparity; "
            "the spatial filter is skipped (on raw z16 depth it biases slopes by millimetres)",
            self.where,
        )
        self.filters = [f for f in self.filters if not isinstance(f, (rs.disparity_transform, rs.spatial_filter))]

    def _color_array(self, color) -> np.ndarray:
        rgb = np.asanyarray(color.get_data())
        if self.color_conversion is not None:
            import cv2

            rgb = cv2.cvtColor(rgb, getattr(cv2, self.color_conversion))
        return np.array(rgb, dtype=np.uint8, copy=True)

    def _depth_array(self, depth) -> np.ndarray:
        return np.asanyarray(depth.get_data()).astype(np.float32) * self.depth_scale

    def half(self, frame) -> _Half | None:
        """A lone frame → its numpy data now (holding the rs frame itself until its partner came crashed
        the process when playback ended); None when it cannot be used without a frameset (alignment)."""
        rs = self.rs
        if self.align is not None:
            return None
        is_depth = frame.get_profile().stream_type() == rs.stream.depth
        if is_depth:
            if self.filters and not self._checked:
                self._checked = True
                self._check_disparity(frame)
            for f in self.filters:  # the filters take a lone depth frame as well as a frameset
                frame = f.process(frame)
        data = self._depth_array(frame) if is_depth else self._color_array(frame)
        return _Half(is_depth, data, frame.get_timestamp(), frame.get_frame_number())

    def __call__(self, pair, index: int) -> RGBDFrame:
        """A frameset, or a (depth, colour) tuple of halves → RGBDFrame."""
        if isinstance(pair, tuple):
            depth, color = pair
            depth_m, rgb, ts_ms = depth.data, color.data, color.timestamp_ms
        else:
            fs = pair
            if self.filters and not self._checked:
                self._checked = True
                self._check_disparity(fs.get_depth_frame())
            for f in self.filters:
                fs = f.process(fs).as_frameset()
            if self.align is not None:
                fs = self.align.process(fs)
            d, c = fs.get_depth_frame(), fs.get_color_frame()
            depth_m, rgb, ts_ms = self._depth_array(d), self._color_array(c), c.get_timestamp()
        if rgb.shape[:2] != depth_m.shape:  # rs.align always gives depth the colour size; a bug if not
            raise CaptureError(
                f"{self.where}: frame {index}: colour {rgb.shape[1]}x{rgb.shape[0]} and aligned "
                f"depth {depth_m.shape[1]}x{depth_m.shape[0]} differ"
            )
        return RGBDFrame(rgb, depth_m, index=index, timestamp_s=ts_ms / 1000.0, name=f"{index:06d}")


class _Half:
    """The numpy data of one lone depth or colour frame."""

    def __init__(self, is_depth: bool, data: np.ndarray, timestamp_ms: float, number: int) -> None:
        self.is_depth, self.data, self.timestamp_ms, self.number = is_depth, data, timestamp_ms, number

    def get_frame_number(self) -> int:
        return self.number


class _Pairer:
    """Turn syncer output into depth+colour pairs: an ``rs.frameset`` or a ``(depth, colour)`` tuple of halves.

    At the start a syncer emits one-frame sets (it has not yet seen both
    streams): a lone depth or colour frame is turned into numpy at once and
    held until its partner comes (timestamps within half a frame period).
    (Joining two lone frames into a composite with an ``rs.processing_block``,
    or keeping the lone rs frame, crashed the process when playback ended.)
    """

    def __init__(self, rs, fps: float, maker: _FrameMaker) -> None:
        self.rs = rs
        self.maker = maker
        self.tolerance_ms = 500.0 / max(fps, 1.0)
        self.held: _Half | None = None
        self.dropped = 0  # lone frames that never found a partner

    def release(self) -> None:
        self.held = None

    def __call__(self, frameset):
        rs = self.rs
        fs = frameset.as_frameset()
        if fs.get_depth_frame() and fs.get_color_frame():
            if self.held is not None:
                log.debug("dropped an unpaired frame %d", self.held.number)
                self.held = None
                self.dropped += 1
            return fs
        lone = None
        for f in fs:
            if f.get_profile().stream_type() in (rs.stream.depth, rs.stream.color):
                lone = self.maker.half(f)
                if lone is None:
                    self.dropped += 1
        del fs, frameset
        if lone is None:
            return None
        held, self.held = self.held, None
        if (
            held is not None
            and held.is_depth != lone.is_depth
            and abs(held.timestamp_ms - lone.timestamp_ms) <= self.tolerance_ms
        ):
            return (held, lone) if held.is_depth else (lone, held)
        if held is not None:
            log.debug("dropped an unpaired frame %d", held.number)
            self.dropped += 1
        self.held = lone
        return None

"""The segmenter: an ONNX model run by onnxruntime in one or two passes (the whole image, then a crop around a
small wound), cleaned, checked for evidence, with the ArUco markers removed."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..errors import SegmentationError
from ..io import grey
from ..markers import MARKER_DICTIONARY, aruco_detector
from .evidence import RejectRule, _count_regions, _reject_from_spec, region_evidence
from .masks import CleanRule, Component, _components, clean_mask
from .model import ModelSpec, _open_session, default_model_path

log = logging.getLogger(__name__)

#: Smallest image side the segmenter accepts (pixels).
MIN_IMAGE_SIDE = 32
#: a marker's quad scaled about its centre by this covers its black border and a white margin of a module
#: and a half (a 4×4 marker is 6 modules across with its border: 6 · 1.5 = 9)
MARKER_MARGIN = 1.5

CropArg = "Literal['auto', 'none'] | tuple[float, float]"


# ----------------------------------------------------------------------------- results


@dataclass
class SegmentationResult:
    """The wound mask of one image.

    ``mask`` bool H×W (True = wound bed); ``probability`` float32 H×W wound
    probability where the model gives one (None for ``mask`` models);
    ``components`` the kept regions, largest first; ``crops`` the boxes
    (x0, y0, x1, y1, end exclusive) segmented in the second pass and ``crop``
    the first of them (None: one pass); ``passes`` how many model runs it took.
    """

    mask: np.ndarray
    probability: np.ndarray | None
    components: list[Component]
    crop: tuple[int, int, int, int] | None = None
    passes: int = 1
    model: str = ""
    crops: list[tuple[int, int, int, int]] = field(default_factory=list)
    #: :func:`region_evidence` of the kept components (and of those the evidence test dropped)
    evidence: list[dict] = field(default_factory=list)
    rejected: list[dict] = field(default_factory=list)
    #: ArUco markers found in the image and kept out of the mask (``Segmenter(markers=...)``)
    markers: int = 0

    @property
    def empty(self) -> bool:
        """No wound found (a valid answer: downstream it is "no wound", never a measurement of nothing)."""
        return not bool(self.mask.any())

    @property
    def area_px(self) -> int:
        return int(self.mask.sum())


# ----------------------------------------------------------------------------- segmenter


def _providers() -> list[str]:
    import onnxruntime as ort

    avail = ort.get_available_providers()
    preferred = [p for p in ("CUDAExecutionProvider", "CoreMLExecutionProvider") if p in avail]
    return preferred + ["CPUExecutionProvider"]


def parse_crop(value: str | tuple | None) -> str | tuple[float, float]:
    """``"auto"`` / ``"none"`` / ``"X,Y"`` (or a tuple) → the ``crop`` argument of :meth:`Segmenter.segment`."""
    if value is None:
        return "auto"
    if isinstance(value, tuple):
        v = value
    else:
        s = str(value).strip().lower()
        if s in ("auto", "none"):
            return s
        try:
            v = tuple(float(t) for t in s.split(","))
        except ValueError:
            raise SegmentationError(f"crop: expected auto, none or X,Y pixel coordinates, got {value!r}") from None
    if len(v) != 2 or not all(math.isfinite(t) for t in v):
        raise SegmentationError(f"crop: expected auto, none or X,Y pixel coordinates, got {value!r}")
    return (float(v[0]), float(v[1]))


class Segmenter:
    """An ONNX wound-bed segmenter.

    ``Segmenter()`` loads the shipped model; ``Segmenter(path)`` a user's model
    described by ``path + ".json"`` or its ONNX metadata (or pass ``spec``).
    The model is checked once at load: its input must take one N×3×H×W image
    at ``input_size`` and its output must fit ``output``; otherwise
    :class:`~woundview.errors.SegmentationError` says what was found.

    ``crop_zoom`` — the second pass runs only when the crop around the wound
    is at least this much smaller than the image (a zoom of 1.5 or more);
    ``crop_margin`` — the crop spans this many times the wound's box;
    ``max_crops`` — where the wounds found are far apart, at most this many (the largest)
    get a crop of their own;
    ``flip`` — also run the mirrored image and average the two outputs
    (logits and probabilities only; twice the time); default: the description's
    optional ``flip`` key, else off;
    ``reject`` — the evidence test on each region found (:class:`RejectRule`; None: off); default:
    the description's optional ``evidence`` key, else :data:`DEFAULT_REJECT`;
    ``markers`` — an OpenCV ArUco dictionary (default ``DICT_4X4_50``, the markers a sweep is registered
    with): the markers found in the image, with their white margin, are never wound (the model marked
    their black-and-white pattern on 10 of 120 phantom family members: docs/segmentation.md §17); they still
    place the second pass's crop where the first pass took them for a wound; None: off;
    ``detect_threshold`` — (probability and logit outputs, ``crop="auto"``) the
    first pass *looks for* wounds at this lower wound probability, and the
    second, finer pass over each crop decides at the model's threshold: a small
    wound the coarse pass is unsure of gets its close look instead of being
    missed.  Where no second pass runs, the model's threshold stands.  Default:
    the description's optional ``detect_threshold`` key, else the threshold.
    """

    def __init__(
        self,
        model_path: str | Path | None = None,
        *,
        spec: ModelSpec | None = None,
        providers: Sequence[str] | None = None,
        clean: CleanRule = CleanRule(),
        crop_zoom: float = 1.5,
        crop_margin: float = 2.0,
        max_crops: int = 3,
        flip: bool | None = None,
        detect_threshold: float | None = None,
        reject: RejectRule | None | Literal["default"] = "default",
        markers: str | None = MARKER_DICTIONARY,
    ) -> None:
        self.path = Path(model_path) if model_path is not None else default_model_path()
        if not self.path.is_file():
            hint = "" if model_path is not None else " (the shipped model is missing from this installation)"
            raise SegmentationError(f"{self.path}: segmentation model file not found{hint}")
        self._session = _open_session(self.path, providers or _providers())
        self.spec = spec if spec is not None else ModelSpec.load(self.path)
        self.clean = clean
        self.crop_zoom = float(crop_zoom)
        self.crop_margin = float(crop_margin)
        # default: what the model's description recommends (key "flip"), else off
        self.flip = bool(self.spec.extra.get("flip", False)) if flip is None else bool(flip)
        self.max_crops = int(max_crops)
        det = self.spec.extra.get("detect_threshold") if detect_threshold is None else detect_threshold
        self.detect_threshold = None if det is None else float(det)
        if self.detect_threshold is not None and not 0.0 < self.detect_threshold <= 1.0:
            raise SegmentationError(f"detect_threshold must be in (0, 1], got {self.detect_threshold}")
        if isinstance(reject, str) and reject == "default":
            reject = _reject_from_spec(self.spec, self.path)
        self.reject = reject
        self.markers = markers
        self._marker_detector = None
        self._check_model()

    def __repr__(self) -> str:
        return f"Segmenter({str(self.path)!r}, {self.spec.name} {self.spec.version})"

    # -- model I/O ---------------------------------------------------------

    def _check_model(self) -> None:
        s, p = self.spec, self.path
        ins = self._session.get_inputs()
        if len(ins) != 1:
            raise SegmentationError(
                f"{p}: expected a model with one image input, it has {len(ins)}: {[i.name for i in ins]}"
            )
        shape = ins[0].shape
        if len(shape) != 4:
            raise SegmentationError(f"{p}: input {ins[0].name!r} has shape {shape}; expected N x 3 x H x W")
        if isinstance(shape[1], int) and shape[1] != 3:
            raise SegmentationError(f"{p}: input {ins[0].name!r} takes {shape[1]} channels; expected 3 (N x 3 x H x W)")
        for dim, want, nm in ((shape[2], s.input_size[0], "height"), (shape[3], s.input_size[1], "width")):
            if isinstance(dim, int) and dim != want:
                raise SegmentationError(
                    f"{p}: input {nm} is fixed at {dim} but the description's input_size is {list(s.input_size)}"
                )
        if "float" not in ins[0].type:
            raise SegmentationError(f"{p}: input type is {ins[0].type}; expected a float tensor")
        self._input_name = ins[0].name
        self._input_dtype = np.float16 if "float16" in ins[0].type else np.float32
        # one dry run: the only reliable check of the output's shape
        out = self._run(np.zeros((*s.input_size, 3), np.uint8))
        self._output_map(out, p)

    def _run(self, rgb: np.ndarray) -> np.ndarray:
        """Resize ``rgb`` to the input size, normalise, run; the raw first output."""
        import cv2

        s = self.spec
        h, w = s.input_size
        H, W = rgb.shape[:2]
        interp = cv2.INTER_AREA if (H > h or W > w) else cv2.INTER_LINEAR
        img = rgb if (H, W) == (h, w) else cv2.resize(rgb, (w, h), interpolation=interp)
        if s.channel_order == "BGR":
            img = img[..., ::-1]
        x = (img.astype(np.float32) / 255.0 - np.asarray(s.mean, np.float32)) / np.asarray(s.std, np.float32)
        x = np.ascontiguousarray(x.transpose(2, 0, 1)[None], dtype=self._input_dtype)
        try:
            return np.asarray(self._session.run(None, {self._input_name: x})[0])
        except Exception as exc:
            raise SegmentationError(
                f"{self.path}: the model failed on a {w}x{h} input ({str(exc).splitlines()[0][:200]})"
            ) from exc

    def _output_map(self, out: np.ndarray, where: Any = "model") -> np.ndarray:
        """The raw output → N-less C×h×w (logits) or h×w (probability, mask) array; checks the shape."""
        s = self.spec
        if out.ndim == 4:
            if out.shape[0] != 1:
                raise SegmentationError(f"{where}: output has batch size {out.shape[0]} for one image")
            c = out.shape[1]
            if s.output == "logits":
                if c < 2 and s.wound_class != 0:
                    raise SegmentationError(
                        f"{where}: 'logits' output has {c} channel(s); expected one per class "
                        f"(wound_class {s.wound_class})"
                    )
                if s.wound_class >= c:
                    raise SegmentationError(f"{where}: output has {c} classes but wound_class is {s.wound_class}")
                return out[0].astype(np.float32)
            if s.output == "probability":
                k = s.wound_class if c > 1 else 0
                if k >= c:
                    raise SegmentationError(f"{where}: output has {c} channels but wound_class is {s.wound_class}")
                return out[0, k].astype(np.float32)
            if c != 1:
                raise SegmentationError(f"{where}: 'mask' output must be N x 1 x h x w or N x h x w, got {out.shape}")
            return out[0, 0]
        if out.ndim == 3 and s.output in ("probability", "mask"):
            if out.shape[0] != 1:
                raise SegmentationError(f"{where}: output has batch size {out.shape[0]} for one image")
            return out[0].astype(np.float32) if s.output == "probability" else out[0]
        expect = "N x C x h x w" if s.output == "logits" else "N x h x w or N x 1 x h x w"
        raise SegmentationError(
            f"{where}: output shape {out.shape} does not fit output '{s.output}'; expected {expect}"
        )

    def predict(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """One model pass over the whole of ``rgb`` → (raw mask, wound probability or None), both at ``rgb``'s size.

        No cleaning.  Logits and probabilities are upsampled bilinearly
        (pixel centres aligned, OpenCV/``align_corners=False``), masks nearest.
        """
        raw, prob, _ = self._predict(rgb)
        return raw, prob

    def _predict(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """:meth:`predict` plus the mirror passes' disagreement |p − p_mirrored| (None without ``flip``)."""
        import cv2

        s = self.spec
        H, W = rgb.shape[:2]
        m = self._output_map(self._run(rgb), self.path)
        diff = None
        if self.flip and s.output != "mask":
            m2 = self._output_map(self._run(np.ascontiguousarray(rgb[:, ::-1])), self.path)[..., ::-1]
            if s.output == "probability":
                diff = np.abs(m - m2)
                if diff.shape != (H, W):
                    diff = cv2.resize(np.ascontiguousarray(diff), (W, H), interpolation=cv2.INTER_LINEAR)
            m = 0.5 * (m + m2)
        if s.output == "logits":
            chw = m
            if chw.shape[1:] != (H, W):
                hwc = cv2.resize(np.ascontiguousarray(chw.transpose(1, 2, 0)), (W, H), interpolation=cv2.INTER_LINEAR)
                chw = hwc.reshape(H, W, -1).transpose(2, 0, 1)
            if chw.shape[0] == 1:  # one binary logit
                prob = 1.0 / (1.0 + np.exp(-chw[0]))
                return prob > 0.5, prob.astype(np.float32), None
            e = np.exp(chw - chw.max(axis=0, keepdims=True))
            prob = (e[s.wound_class] / e.sum(axis=0)).astype(np.float32)
            return chw.argmax(axis=0) == s.wound_class, prob, None
        if s.output == "probability":
            prob = m if m.shape == (H, W) else cv2.resize(m, (W, H), interpolation=cv2.INTER_LINEAR)
            return prob > s.threshold, prob.astype(np.float32), None if diff is None else diff.astype(np.float32)
        lbl = m
        if lbl.shape != (H, W):
            lbl = cv2.resize(lbl.astype(np.float32), (W, H), interpolation=cv2.INTER_NEAREST)
        return np.rint(lbl).astype(np.int64) == s.wound_class, None, None

    # -- the public call -----------------------------------------------------

    def segment(self, rgb: np.ndarray, *, crop: Any = "auto", name: str = "image") -> SegmentationResult:
        """Segment the wound bed of one RGB uint8 H×W×3 image (``name`` labels errors).

        ``crop``: ``"auto"`` (two passes where the wound is small), ``"none"``
        (the whole image once) or ``(x, y)`` (around that pixel; keeps the wound there).
        """
        _check_image(rgb, name)
        crop = parse_crop(crop)
        if isinstance(crop, tuple):
            return self._segment_at_point(rgb, crop, name)
        result, diff = self._segment_passes(rgb, crop)
        if self.reject is not None:
            self._apply_reject(rgb, result, diff)
        return result

    def _segment_passes(self, rgb: np.ndarray, crop: str) -> tuple[SegmentationResult, np.ndarray | None]:
        """The one or two passes of :meth:`segment` (no evidence test) → (result, mirror disagreement map)."""
        result, diff = self._model_passes(rgb, crop)
        markers = self._marker_region(rgb)
        if markers is None:
            return result, diff
        # after the passes: a marker the first pass took for a wound still places the crop (markers lie beside
        # the wound, and a small wound the first pass missed is found in that crop), but is never the wound
        mask, comps = clean_mask(result.mask & ~markers, self.clean)
        prob = None if result.probability is None else np.where(markers, 0.0, result.probability).astype(np.float32)
        return SegmentationResult(
            mask, prob, comps, result.crop, result.passes, result.model, result.crops, markers=_count_regions(markers)
        ), diff

    def _model_passes(self, rgb: np.ndarray, crop: str) -> tuple[SegmentationResult, np.ndarray | None]:
        raw, prob, diff = self._predict(rgb)
        mask, comps = clean_mask(raw, self.clean)
        result = SegmentationResult(mask, prob, comps, None, 1, self.spec.name)
        if crop == "none":
            return result, diff
        candidates = comps
        if self.detect_threshold is not None and prob is not None and self.spec.output != "mask":
            candidates = clean_mask(prob > self.detect_threshold, self.clean)[1]
        if not candidates:
            return result, diff
        boxes = self._crop_boxes(rgb.shape[:2], candidates)
        if not boxes:
            return result, diff
        # paste back: inside the crops the second (finer) pass replaces the first (OR where crops
        # overlap); outside them the first pass stands
        covered = np.zeros(mask.shape, bool)
        fine = np.zeros(mask.shape, bool)
        fine_p = np.zeros(mask.shape, np.float32) if prob is not None else None
        fine_d = np.zeros(mask.shape, np.float32) if diff is not None else None
        for x0, y0, x1, y1 in boxes:
            raw2, prob2, diff2 = self._predict(np.ascontiguousarray(rgb[y0:y1, x0:x1]))
            covered[y0:y1, x0:x1] = True
            fine[y0:y1, x0:x1] |= raw2
            if fine_p is not None and prob2 is not None:
                np.maximum(fine_p[y0:y1, x0:x1], prob2, out=fine_p[y0:y1, x0:x1])
            if fine_d is not None and diff2 is not None:
                np.maximum(fine_d[y0:y1, x0:x1], diff2, out=fine_d[y0:y1, x0:x1])
        raw_all = np.where(covered, fine, mask)
        if fine_p is not None:
            prob = np.where(covered, fine_p, prob).astype(np.float32)
        if fine_d is not None:
            diff = np.where(covered, fine_d, diff).astype(np.float32)
        mask2, comps2 = clean_mask(raw_all, self.clean)
        return SegmentationResult(mask2, prob, comps2, boxes[0], 1 + len(boxes), self.spec.name, boxes), diff

    def _marker_region(self, rgb: np.ndarray) -> np.ndarray | None:
        """The pixels of the ArUco markers in ``rgb`` and their white margin (None: none found, or off)."""
        if not self.markers:
            return None
        import cv2

        if self._marker_detector is None:
            self._marker_detector = aruco_detector(self.markers)
        corners, _ids, _ = self._marker_detector.detectMarkers(grey(rgb))
        if not corners:
            return None
        region = np.zeros(rgb.shape[:2], np.uint8)
        for q in corners:
            q = np.asarray(q, float).reshape(4, 2)
            centre = q.mean(axis=0)
            cv2.fillConvexPoly(region, np.round(centre + MARKER_MARGIN * (q - centre)).astype(np.int32), 1)
        return region.astype(bool)

    def _apply_reject(self, rgb: np.ndarray, result: SegmentationResult, diff: np.ndarray | None) -> None:
        """Drop (in place) the components of ``result`` whose evidence fails :attr:`reject`."""
        if not result.components or result.probability is None:
            return
        labels, comps = _components(result.mask)
        ev = region_evidence(rgb, labels, comps, result.probability, diff)
        keep = [i for i, e in enumerate(ev) if self.reject.passes(e)]
        result.evidence = [ev[i] for i in keep]
        result.rejected = [ev[i] for i in range(len(ev)) if i not in keep]
        if not result.rejected:
            return
        result.mask = np.isin(labels, np.array(keep, dtype=labels.dtype) + 1) if keep else np.zeros_like(result.mask)
        result.components = sorted((comps[i] for i in keep), key=lambda c: -c.area_px)
        log.debug("rejected %d region(s) without the evidence of a wound: %s", len(result.rejected), result.rejected)

    def _crop_boxes(self, shape: tuple[int, int], comps: list[Component]) -> list[tuple[int, int, int, int]]:
        """Second-pass crops: one around all kept wounds where that is small in the frame, else one
        around each of the (at most ``max_crops``) largest wounds that is small."""
        box = self._crop_box(shape, _union_box(comps))
        if box is not None:
            return [box]
        if len(comps) == 1:
            return []
        boxes = [self._crop_box(shape, c.bbox) for c in comps[: self.max_crops]]
        return [b for b in boxes if b is not None]

    def _crop_box(self, shape: tuple[int, int], wound: tuple[int, int, int, int]) -> tuple[int, int, int, int] | None:
        """The second-pass crop around a wound box, or None where the wound is not small in the frame.

        The crop has the model's aspect, spans ``crop_margin`` × the wound box and
        never less than the model's input size (so it is run at full resolution
        or finer), is shifted to lie inside the image, and is used only if it
        zooms in by ``crop_zoom`` or more over the first pass.
        """
        H, W = shape
        h, w = self.spec.input_size
        x0, y0, x1, y1 = wound
        f = max(1.0, self.crop_margin * (x1 - x0) / w, self.crop_margin * (y1 - y0) / h)
        cw, ch = min(W, int(math.ceil(w * f))), min(H, int(math.ceil(h * f)))
        if min(W / cw, H / ch) < self.crop_zoom:
            return None
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        bx = int(round(min(max(cx - cw / 2, 0), W - cw)))
        by = int(round(min(max(cy - ch / 2, 0), H - ch)))
        return bx, by, bx + cw, by + ch

    def _segment_at_point(self, rgb: np.ndarray, point: tuple[float, float], name: str) -> SegmentationResult:
        """A crop of the input size around (x, y), doubled while the wound under it runs off the crop."""
        H, W = rgb.shape[:2]
        px, py = point
        if not (0 <= px <= W - 1 and 0 <= py <= H - 1):
            raise SegmentationError(f"{name}: crop point ({px:g}, {py:g}) is outside the {W}x{H} image")
        h, w = self.spec.input_size
        f, passes = 1.0, 0
        while True:
            cw, ch = min(W, int(math.ceil(w * f))), min(H, int(math.ceil(h * f)))
            bx = int(round(min(max(px - cw / 2, 0), W - cw)))
            by = int(round(min(max(py - ch / 2, 0), H - ch)))
            raw, prob_c = self.predict(np.ascontiguousarray(rgb[by : by + ch, bx : bx + cw]))
            passes += 1
            m, _ = clean_mask(
                raw,
                CleanRule(
                    self.clean.fill_holes,
                    self.clean.min_area_fraction * (H * W) / raw.size,
                    self.clean.min_area_px,
                    keep_fraction=0.0,
                ),
            )
            labels, comps = _components(m)
            if not comps:
                sel = np.zeros_like(m)
            else:
                lx, ly = int(round(px)) - bx, int(round(py)) - by
                k = labels[ly, lx]
                if k == 0:  # the nearest component to the point
                    ys, xs = np.nonzero(labels)
                    j = np.argmin((xs - lx) ** 2 + (ys - ly) ** 2)
                    k = labels[ys[j], xs[j]]
                sel = labels == k
            touches = sel.any() and (sel[0].any() or sel[-1].any() or sel[:, 0].any() or sel[:, -1].any())
            whole = cw == W and ch == H
            if not touches or whole or passes >= 4:
                break
            f *= 2.0
        mask = np.zeros((H, W), bool)
        mask[by : by + ch, bx : bx + cw] = sel
        prob = None
        if prob_c is not None:
            prob = np.zeros((H, W), np.float32)
            prob[by : by + ch, bx : bx + cw] = prob_c
        _, comps = _components(mask)
        box = (bx, by, bx + cw, by + ch)
        return SegmentationResult(mask, prob, comps, box, passes, self.spec.name, [box])


#: the evidence test :class:`Segmenter` applies by default where the model's description has no ``evidence`` key
#: (chosen for model 1.1 in docs/segmentation.md, "Session 5"; the shipped 2.1 states the same values in its own)


def _union_box(comps: list[Component]) -> tuple[int, int, int, int]:
    return (
        min(c.bbox[0] for c in comps),
        min(c.bbox[1] for c in comps),
        max(c.bbox[2] for c in comps),
        max(c.bbox[3] for c in comps),
    )


def _check_image(rgb: Any, name: str) -> None:
    if not isinstance(rgb, np.ndarray):
        raise SegmentationError(f"{name}: expected a numpy image array, got {type(rgb).__name__}")
    if rgb.ndim == 2 or (rgb.ndim == 3 and rgb.shape[2] == 1):
        raise SegmentationError(
            f"{name}: a grey (single-channel) image of shape {rgb.shape}; the segmenter needs a colour RGB image"
        )
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise SegmentationError(f"{name}: expected an H x W x 3 RGB image, got shape {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise SegmentationError(f"{name}: expected 8-bit (uint8) colour, got {rgb.dtype}")
    if min(rgb.shape[:2]) < MIN_IMAGE_SIDE:
        raise SegmentationError(
            f"{name}: image is {rgb.shape[1]}x{rgb.shape[0]} pixels; too small to segment "
            f"(at least {MIN_IMAGE_SIDE} on each side)"
        )
    # a colour image whose channels are all equal is a grey photograph: colour is what the model reads
    step = max(1, min(rgb.shape[:2]) // 64)
    sub = rgb[::step, ::step].astype(np.int16)
    if np.abs(sub[..., 0] - sub[..., 1]).max() <= 1 and np.abs(sub[..., 1] - sub[..., 2]).max() <= 1:
        raise SegmentationError(f"{name}: the image is grey (R = G = B everywhere); the segmenter needs colour")

"""The options a ``measure`` run is told, as one JSON-able value.

``woundview measure``, ``woundview store add`` and ``woundview reanalyze`` take the same options; the store keeps
them with each version it measured (``parameters.options``), so that a later re-analysis can run the capture
again as it was run the first time (its head direction, registration and mesher), with only the pipeline and the
model new.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from ..errors import InputError

#: the options a re-analysis takes over from the version it re-runs when the command does not set them
INHERITED = ("registration", "mesher", "head_direction", "filters")


@dataclass(frozen=True)
class MeasureOptions:
    """keyframes: number of keyframes (None: the pipeline's default, 4); frame_ids: explicit keyframes;
    registration, mesher, head_direction: as ``measure``'s options; model: ONNX path (None: the shipped one);
    filters: a recording's depth filters on (False: ``--no-filters``)."""

    keyframes: int | None = None
    frame_ids: tuple[int, ...] | None = None
    registration: str = "odometry"
    mesher: str = "bspline"
    head_direction: str = "image-up"
    model: str | None = None
    filters: bool = True

    def config(self):
        """The :class:`~woundview.pipeline.measure.MeasureConfig` these options make (InputError if invalid)."""
        from .measure import MeasureConfig
        from .reconstruct import ReconstructConfig

        try:
            rc = ReconstructConfig(
                keyframes=self.keyframes or 4,
                frame_ids=self.frame_ids,
                registration=self.registration,
                mesher=self.mesher,
            )
            return MeasureConfig(reconstruct=rc, head_direction=self.head_direction, model=self.model)
        except InputError as exc:
            raise InputError(f"options: {exc}") from exc

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["frame_ids"] = None if self.frame_ids is None else [int(i) for i in self.frame_ids]
        return d

    @classmethod
    def from_json(cls, d: dict | None) -> MeasureOptions:
        """Options stored with a version; unknown keys are ignored (a later release may add some)."""
        if not isinstance(d, dict):
            return cls()
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in d.items() if k in names}
        if kw.get("frame_ids") is not None:
            kw["frame_ids"] = tuple(int(i) for i in kw["frame_ids"])
        return cls(**kw)

    def with_(self, **changes) -> MeasureOptions:
        return replace(self, **changes)

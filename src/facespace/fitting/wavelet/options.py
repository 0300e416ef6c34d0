"""Options of the wavelet fit (thesis §5.2.2 constants and facespace's departures)."""
from __future__ import annotations

from dataclasses import dataclass, replace

from ...errors import FacespaceError, check_numbers


@dataclass(frozen=True)
class WaveletFitOptions:
    """Parameters of :func:`fit_wavelet_to_scan` (defaults: thesis §5.2 / author's tools)."""

    init: str = "global"                 # "global" (facespace) or "landmarks" (thesis)
    init_levels: int = 3                 # landmark-only initialisation on levels 0..2
    init_passes: int = 4
    init_box: float = 1.0                # c2 = c3 during initialisation
    init_regularization_weight: float = 1000.0
    box: float = 0.5                     # c2 = c3 during refinement
    regularization_weight: float = 100.0  # w_R (thesis: 100 or 0)
    data_weight: float = 1.0             # w_D
    landmark_weight: float | None = None  # w_L, first pass of a level: None = 0.5 (author's
    #                                       tool) after the landmark init, 0 after the global
    #                                       init (whose fit used the landmarks already)
    projection_box: float = 3.0          # global init: box of the projection onto local models
    global_box: float = 1.0              # global init: c2 = c3 of the global fit (thesis 1)
    landmark_weight_later: float = 0.0
    temporal_weight: float = 1.0         # w_T (sequences)
    passes: tuple[int, ...] | None = None  # per level; default J + 1 − j (global init: 1)
    coarse_stride: int = 2               # facespace: data term on every 2nd grid row/column
    #                                       below the two finest levels (1 = all points)
    max_distance_mm: float = 10.0
    max_angle_deg: float = 45.0
    reject_boundary: bool = True
    max_tangential_mm: float = 3.0       # in-plane offset of the target clipped (author)
    rigid_refinement: bool = True
    estimate_scale: bool = False
    alternations: int = 1                # w2 / w3 alternations per coefficient visit
    regularize_deviation: bool = True    # facespace: E_R on U²(f − f̄) (thesis: U²(f))
    group: str | None = None             # linear models: expression group (local multiple PCA)

    def data_stride(self, level: int, levels: int) -> int:
        """Grid stride of the data term at a level: every point on the finest two levels,
        every ``coarse_stride``-th row and column below (their bases span many points)."""
        return 1 if level >= levels - 1 else self.coarse_stride

    def level_passes(self, levels: int) -> list[int]:
        if self.passes is not None:
            return [int(p) for p in self.passes][: levels + 1]
        if self.init == "global":
            return [1] * (levels + 1)
        return [levels + 1 - j for j in range(levels + 1)]

    def resolved(self) -> "WaveletFitOptions":
        """The options with the init-dependent defaults filled in."""
        if self.landmark_weight is None:
            return replace(self, landmark_weight=0.0 if self.init == "global" else 0.5)
        return self

    def __post_init__(self) -> None:
        self.validate()                  # options check themselves when built

    def validate(self) -> None:
        if self.init not in ("global", "landmarks"):
            raise FacespaceError(f"unknown wavelet fit initialisation {self.init!r} (known: "
                                 "global, landmarks)")
        check_numbers(self, nonnegative=(  # options check themselves when built
            "init_box", "box", "projection_box", "global_box", "init_levels", "init_passes",
            "init_regularization_weight", "regularization_weight", "data_weight",
            "landmark_weight", "landmark_weight_later", "temporal_weight", "max_tangential_mm",
            "alternations"),
        positive=(
            "coarse_stride", "max_distance_mm", "max_angle_deg"))

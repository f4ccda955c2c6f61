"""Lossless packing of DFT-magnitude descriptors: drop the entries that mirror others, keep every L2 distance.

The 2D DFT ``F`` of a real (R, S) array is conjugate symmetric, ``F[k, l] = conj(F[-k mod R, -l mod S])``,
so its magnitude is point symmetric. :class:`bevpr.models.aggregators.DFTAggregator` lays its descriptor
out as: per channel, ``fftshift`` (shifted index ``i`` holds frequency ``(i - R // 2) mod R``), the
centred ``crop x crop`` window starting at ``R // 2 - crop // 2`` (resp. ``S``), flattened row-major,
channels concatenated, the whole vector L2-normalized (a common scale, which keeps the symmetry).

For an even crop ``c`` of a grid larger than it (the default: c = 16 of R x S = 40 x 120) the window holds
frequencies ``[-c/2, c/2)`` on each axis. An entry ``(k, l)`` mirrors ``(-k, -l)``, which lies in the
window unless ``k = -c/2`` or ``l = -c/2`` (its mirror ``+c/2`` is just outside):

- ``(0, 0)`` mirrors itself: 1 entry kept as is;
- the row ``k = -c/2`` and the column ``l = -c/2`` (2c - 1 = 31 entries) have no mirror in the crop: kept as is;
- the other (c - 1)^2 - 1 = 224 entries form 112 mirror pairs: one value per pair, scaled by sqrt(2).

So 1 + 31 + 112 = 144 of 256 per channel. For two descriptors ``a``, ``b`` the pair terms contribute
``2 (a_p - b_p)^2 = (sqrt(2) a_p - sqrt(2) b_p)^2``: the packed vectors have exactly the same L2
distances (and dot products). Grids equal to the crop (R = c: the edge row mirrors itself) or odd are
handled by the same rule, computed from (R, S, c) rather than assumed; a descriptor that breaks the
symmetry is refused by :meth:`DFTPacking.check` rather than packed into wrong distances.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


def _mirror_in_crop(n: int, crop: int) -> np.ndarray:
    """(crop,) index within the crop of each entry's mirror frequency along an axis of length n, -1 if outside."""
    start = n // 2 - crop // 2
    freq = (start + np.arange(crop) - n // 2) % n
    mirror = ((-freq) % n + n // 2) % n - start  # shifted index of -freq, relative to the crop start
    return np.where((mirror >= 0) & (mirror < crop), mirror, -1)


@dataclass(frozen=True)
class DFTPacking:
    """Packing of (N, channels * crop * crop) DFT descriptors of (rings x sectors) polar BEVs.

    Attributes:
        rings, sectors: R, S of the polar BEV the DFT ran over.
        crop: side of the centred frequency crop.
        channels: channels of the (reduced) polar BEV.
    """

    rings: int
    sectors: int
    crop: int
    channels: int = 1

    def __post_init__(self):
        if min(self.rings, self.sectors) < self.crop or self.crop < 1 or self.channels < 1:
            raise ValueError(f"DFTPacking: needs crop <= rings, sectors and channels >= 1, got {self}")
        mr, ms = _mirror_in_crop(self.rings, self.crop), _mirror_in_crop(self.sectors, self.crop)
        c = self.crop
        rows, cols = np.meshgrid(np.arange(c), np.arange(c), indexing="ij")
        own = (rows * c + cols).ravel()
        has = ((mr[rows] >= 0) & (ms[cols] >= 0)).ravel()
        partner = np.where(has, (mr[rows] * c + ms[cols]).ravel().clip(0), own)
        keep = partner >= own  # one of each pair (the first in row-major order), every self-paired / unpaired
        offsets = (np.arange(self.channels) * c * c)[:, None]
        object.__setattr__(self, "_keep", (own[keep] + offsets).ravel())
        object.__setattr__(self, "_partner", (partner[keep] + offsets).ravel())
        object.__setattr__(
            self, "_scale", np.tile(np.where(partner[keep] != own[keep], np.sqrt(2.0), 1.0), self.channels)
        )

    @property
    def full_dim(self) -> int:
        return self.channels * self.crop * self.crop

    @property
    def packed_dim(self) -> int:
        return int(len(self._keep))

    @property
    def num_pairs(self) -> int:
        """Mirror pairs per channel (112 for crop 16 of a larger grid)."""
        return int((self._scale != 1.0).sum()) // self.channels

    def to_dict(self) -> dict:
        return {"kind": "dft_symmetric", **asdict(self)}

    @classmethod
    def from_dict(cls, d: dict | None) -> DFTPacking | None:
        if not d:
            return None
        if d.get("kind") != "dft_symmetric":
            raise ValueError(f"unknown descriptor packing {d.get('kind')!r}; expected 'dft_symmetric'")
        return cls(int(d["rings"]), int(d["sectors"]), int(d["crop"]), int(d.get("channels", 1)))

    def check(self, x: np.ndarray, tol: float = 1e-4, what: str = "descriptors") -> None:
        """Raise ValueError when (N, full_dim) ``x`` is not point symmetric within ``tol`` (absolute)."""
        if x.ndim != 2 or x.shape[1] != self.full_dim:
            raise ValueError(f"{what}: expected (N, {self.full_dim}) DFT descriptors for {self}, got {x.shape}")
        if len(x):
            err = np.abs(x[:, self._keep] - x[:, self._partner]).max(axis=1)
            bad = np.flatnonzero(err > tol)
            if len(bad):
                raise ValueError(
                    f"{what}: row {bad[0]} is not the DFT magnitude of a real {self.rings}x{self.sectors} polar BEV "
                    f"(mirrored entries differ by {err[bad[0]]:.3g} > {tol}); build the index without DFT packing"
                )

    def pack(self, x: np.ndarray) -> np.ndarray:
        """(N, full_dim) -> (N, packed_dim) float32 with the same pairwise L2 distances.

        A pair is stored as (a + b) / sqrt(2), which is sqrt(2) a when the two mirror entries are equal."""
        x = np.asarray(x, np.float32)
        return ((x[:, self._keep] + x[:, self._partner]) * (self._scale / 2.0).astype(np.float32)).astype(np.float32)

    def unpack(self, p: np.ndarray) -> np.ndarray:
        """(N, packed_dim) -> (N, full_dim): the full descriptors back (mirror entries set equal)."""
        p = np.asarray(p, np.float32)
        out = np.empty((len(p), self.full_dim), np.float32)
        v = p / self._scale.astype(np.float32)
        out[:, self._keep] = v
        out[:, self._partner] = v
        return out


def packing_for_model(model) -> DFTPacking | None:
    """The packing of a :class:`~bevpr.models.place_model.PlaceModel` whose aggregator is a DFT head over its
    polar BEV (middle fusion included); None for any other descriptor (GeM, panorama, late fusion)."""
    from bevpr.models.aggregators import DFTHead

    agg = getattr(model, "aggregator", None)
    if not getattr(model, "is_bev", False) or not isinstance(agg, DFTHead) or not agg.dft.normalize:
        return None
    if getattr(getattr(model, "fusion", None), "mode", None) == "late":
        return None
    crop = int(agg.dft.crop)
    return DFTPacking(int(model.num_rings), int(model.num_sectors), crop, int(agg.out_dim) // crop**2)

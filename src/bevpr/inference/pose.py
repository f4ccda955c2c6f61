"""Metric 3-DoF pose of a query relative to a map frame from their Cartesian BEVs.

Conventions (docs/design.md): a Cartesian BEV (B, C, X, Y) has rows growing with body +x (forward) and
columns with body +y (left), cells of ``2 r / X`` metres. For a query at map pose (p_q, psi_q) and a map
frame at (p_c, psi_c) the relative pose is ``T_c_q``: rotation ``delta = psi_q - psi_c`` and translation
``t = R(-psi_c) (p_q - p_c)`` (metres, in the map frame's body axes). A landmark at ``u`` in the query's
body frame lies at ``R(delta) u + t`` in the map frame's, so with the query BEV rotated into the map
frame's heading, ``Qr(v) = Q(R(-delta) v)``, the map frame's BEV is ``C(v) = Qr(v - t)``: the phase
correlation of ``Qr`` and ``C`` peaks at ``t``. The query's map pose is then ``p_q = p_c + R(psi_c) t``,
``psi_q = psi_c + delta``.

Steps (all batched over query-candidate pairs and yaw hypotheses, no Python loop over pairs):

1. coarse relative yaw: the ``yaw_hypotheses`` highest peaks of the polar phase correlation
   (:func:`bevpr.models.yaw.phase_correlation`; one sector, 3 deg at S = 120), e.g. the best peak and a
   second one, which catches the 180-degree ambiguity of streets driven the other way;
2. finer heading: around each hypothesis a grid of ``yaw_steps`` yaws ``yaw_step_deg`` apart; the query
   BEV is rotated by each, phase-correlated with the map frame's BEV, and the yaw with the highest
   translation-correlation peak wins, refined by a parabola through its neighbours' peaks;
3. translation at that yaw: the integer peak of the 2D phase correlation, refined to ``1/upsample``
   cell by a local matrix-DFT upsampling of the correlation surface (Guizar-Sicairos et al. 2008) and a
   parabola on the upsampled surface.

Both BEVs are multiplied by a radial raised-cosine window (a disk, so rotation does not move it) so
that the circular wrap-around of the FFT and the rotated query's empty corners do not correlate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from bevpr.errors import ConfigError
from bevpr.geometry.polar import cartesian_to_polar
from bevpr.geometry.transforms import wrap_angle
from bevpr.models.yaw import phase_correlation


@dataclass(frozen=True)
class PoseConfig:
    """Settings of :func:`estimate_relative_pose` (the ``pose`` group of ``conf/localize.yaml``).

    Attributes:
        yaw_hypotheses: polar-correlation peaks refined per pair (2: best and runner-up).
        upsample: sub-cell resolution of the translation peak (1/upsample cell before the parabola).
        window_taper: fraction of the disk radius over which the radial window falls from 1 to 0.
        whiten: exponent of the cross-power normalization (1: phase correlation; 0: plain correlation;
            0.5 weighs the low frequencies that smooth BEV features carry more).
        iterations: rounds of (yaw about the common origin, translation at that yaw).
        fuse_radius_m: when > 0, the position is the average of the candidates' position estimates
            within this radius of the chosen one, weighted by ``exp(fuse_beta * (peak - chosen peak))``
            (neighbouring map frames on both sides of the query cancel each other's bias); the
            heading likewise (circular mean).
        translation_gain: factors on the estimated translation (forward, left) of the map frame's
            axes: learned BEVs partly stay anchored to their grid, which shrinks the correlation's
            shift towards zero; the gain is fitted on val (least squares on correctly retrieved
            queries), never on test. (1, 1): none.
        num_rings: rings of the polar BEV used for the coarse yaw (sectors: the model's S).
        bev_grid_size: cells per side of the Cartesian BEV that poses are estimated on (None: the
            encoder's own grid). A finer grid over the same square, rendered by the encoder with its
            trained weights (:meth:`~bevpr.models.encoders.vanilla_bev.VanillaBEVEncoder.at_grid`;
            encoders whose weights depend on the grid cannot) and stored in the map; it costs one more
            encoder pass per query (the backbone pass is shared) and ``(bev_grid_size / X)^2`` the map's
            BEV storage and the correlation time. With ``bev_source=lidar`` it is the raster's grid
            (any size: no encoder pass).
        bev_source: what the Cartesian pose BEVs are: ``image``, the encoder's visual BEV, or ``lidar``,
            a training-free raster of the scan on the same square (:func:`bevpr.inference.lidar_bev.lidar_bev`;
            models with LiDAR input only). Every step, the coarse yaw included, then runs on the raster.
    """

    # the defaults of the Python API and of conf/pose/bev.yaml (which reads them from here); whiten,
    # window_taper, iterations and the fusion were chosen on the val region of the default world
    # (experiments/localization_results.py: grid and rule; the test figures: its .md)
    yaw_hypotheses: int = 1
    upsample: int = 10
    window_taper: float = 0.2
    whiten: float = 0.1
    iterations: int = 1
    fuse_radius_m: float = 1.5
    fuse_beta: float = 100.0
    translation_gain: tuple[float, float] = (1.0, 1.0)
    num_rings: int = 16
    bev_grid_size: int | None = None
    bev_source: str = "image"

    def __post_init__(self):
        if self.bev_source not in BEV_SOURCES:
            raise ConfigError(f"pose.bev_source: expected one of {list(BEV_SOURCES)}, got {self.bev_source!r}")


BEV_SOURCES = ("image", "lidar")


@dataclass
class RelativePose:
    """Pose of each query relative to its map frame (``T_c_q``), per pair (P = number of pairs).

    Attributes:
        yaw: (P,) radians in (-pi, pi], ``psi_q - psi_c``.
        translation: (P, 2) metres, the query's body origin in the map frame's body axes (x fwd, y left).
        peak: (P,) height of the translation phase-correlation peak in [0, 1] (1: identical up to the pose).
        sharpness: (P,) peak-to-sidelobe ratio: (peak - mean) / std of the correlation surface outside
            the 3x3 cells around the peak.
        yaw_peak_ratio: (P,) chosen hypothesis' peak over the best other hypothesis' (1 when only one).
    """

    yaw: np.ndarray
    translation: np.ndarray
    peak: np.ndarray
    sharpness: np.ndarray
    yaw_peak_ratio: np.ndarray


_WINDOW_CACHE: dict[tuple, torch.Tensor] = {}


def radial_window(X: int, Y: int, taper: float, device=None, dtype=torch.float32) -> torch.Tensor:
    """(X, Y) weights: 1 inside radius (1 - taper) r, raised cosine down to 0 at the inscribed radius r."""
    key = (X, Y, float(taper), device, dtype)
    w = _WINDOW_CACHE.get(key)
    if w is None:
        with torch.inference_mode(False):  # cached: a normal tensor, also usable outside inference mode
            cx = (torch.arange(X, dtype=torch.float64) + 0.5) * 2.0 / X - 1.0
            cy = (torch.arange(Y, dtype=torch.float64) + 0.5) * 2.0 / Y - 1.0
            rad = torch.sqrt(cx[:, None] ** 2 + cy[None, :] ** 2)
            t = ((rad - (1.0 - taper)) / max(taper, 1e-6)).clamp(0.0, 1.0)
            w = (0.5 * (1.0 + torch.cos(math.pi * t))).to(device=device, dtype=dtype)
        _WINDOW_CACHE[key] = w
    return w


def warp_bev(bev: torch.Tensor, yaw: torch.Tensor, shift: torch.Tensor | None = None) -> torch.Tensor:
    """Move Cartesian BEVs (P, C, X, Y) by a rigid motion: ``out(v) = bev(R(-yaw) (v - shift))``, bilinear.

    ``yaw`` (P,) radians CCW, ``shift`` (P, 2) cells (rows, columns) or None. A landmark at body point u
    of the input lies at ``R(yaw) u + shift`` in the output (cells that come from outside are zero).
    """
    P, _, X, Y = bev.shape
    cx = (torch.arange(X, device=bev.device, dtype=torch.float32) + 0.5) * 2.0 / X - 1.0  # rows: x / r
    cy = (torch.arange(Y, device=bev.device, dtype=torch.float32) + 0.5) * 2.0 / Y - 1.0  # cols: y / r
    x, y = torch.meshgrid(cx, cy, indexing="ij")
    x, y = x.expand(P, X, Y), y.expand(P, X, Y)
    if shift is not None:
        x = x - shift[:, 0, None, None].float() * (2.0 / X)
        y = y - shift[:, 1, None, None].float() * (2.0 / Y)
    c, s = torch.cos(yaw.float())[:, None, None], torch.sin(yaw.float())[:, None, None]
    grid = torch.stack([-s * x + c * y, c * x + s * y], dim=-1)  # R(-yaw)(x, y) as (column, row) for grid_sample
    return F.grid_sample(bev.float(), grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def cross_power(query: torch.Tensor, reference: torch.Tensor, whiten: float = 1.0, eps: float = 1e-8) -> torch.Tensor:
    """Normalized cross-power spectrum (P, X, Y) complex of BEVs (P, C, X, Y), summed over channels.

    ``conj(fft2(query)) * fft2(reference)`` divided by its magnitude to the power ``whiten`` and scaled
    so that the mean magnitude is 1: the inverse transform is then at most 1, and exactly 1 at the shift
    of a reference that is the query translated. The Nyquist row and column (even sizes) are zeroed: a
    real signal's shift along them is ambiguous.
    """
    q = torch.fft.fft2(query.float())
    r = torch.fft.fft2(reference.float())
    cross = (torch.conj(q) * r).sum(dim=1)
    mag = cross.abs()
    if whiten:
        cross = cross / (mag + eps) ** whiten
    X, Y = cross.shape[-2:]
    if X % 2 == 0:
        cross[:, X // 2, :] = 0
    if Y % 2 == 0:
        cross[:, :, Y // 2] = 0
    return cross / (cross.abs().mean(dim=(-2, -1), keepdim=True) + eps)


_TABLE_CACHE: dict[tuple, torch.Tensor] = {}


def _offset_table(n: int, u: int, device=None) -> torch.Tensor:
    """(2u + 1, n) complex64: ``exp(2 pi i o f / n)`` for offsets o = -1, -1 + 1/u, ..., 1 (cells) and the
    FFT frequencies f of a length-n axis (the inverse DFT evaluated at those offsets)."""
    key = (n, u, device)
    t = _TABLE_CACHE.get(key)
    if t is None:
        with torch.inference_mode(False):  # cached: a normal tensor, also usable outside inference mode
            off = (torch.arange(2 * u + 1, dtype=torch.float64) - u) / u
            f = torch.fft.fftfreq(n, d=1.0 / n).double()
            ang = (2 * math.pi / n) * off[:, None] * f[None]
            t = torch.polar(torch.ones_like(ang), ang).to(device=device, dtype=torch.complex64)
        _TABLE_CACHE[key] = t
    return t


def _phase_ramp(k: torch.Tensor, n: int) -> torch.Tensor:
    """(P, n) complex64 ``exp(2 pi i k f / n)``: moves the inverse DFT's origin to the (integer) peak k (P,)."""
    f = torch.fft.fftfreq(n, d=1.0 / n).to(k.device).float()
    ang = (2 * math.pi / n) * k.float()[:, None] * f[None]
    return torch.polar(torch.ones_like(ang), ang)


def _signed(k: torch.Tensor, n: int) -> torch.Tensor:
    return torch.where(k > n // 2, k - n, k)


def _parabola(cm: torch.Tensor, c0: torch.Tensor, cp: torch.Tensor) -> torch.Tensor:
    """Vertex offset in (-0.5, 0.5) of the parabola through (-1, cm), (0, c0), (1, cp)."""
    den = cm - 2 * c0 + cp
    return torch.where(den.abs() > 1e-12, 0.5 * (cm - cp) / den, torch.zeros_like(den)).clamp(-0.5, 0.5)


def correlation_peak(cross: torch.Tensor, upsample: int = 10) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sub-cell peak of the phase correlation of a cross-power spectrum (P, X, Y).

    Returns shift (P, 2) cells (row, column; the reference is the query translated by it), peak height
    (P,) and the peak-to-sidelobe ratio (P,).
    """
    P, X, Y = cross.shape
    surf = torch.fft.ifft2(cross).real  # (P, X, Y)
    flat = surf.flatten(1)
    k = flat.argmax(dim=1)
    kx, ky = _signed(k // Y, X).float(), _signed(k % Y, Y).float()
    # peak-to-sidelobe ratio outside the 3x3 cells around the integer peak
    ii = torch.arange(X, device=cross.device)[None, :, None]
    jj = torch.arange(Y, device=cross.device)[None, None, :]
    dx = torch.remainder(ii - (k // Y)[:, None, None] + 1, X)
    dy = torch.remainder(jj - (k % Y)[:, None, None] + 1, Y)
    side = ~((dx <= 2) & (dy <= 2))
    n_side = side.sum(dim=(1, 2)).clamp(min=1)
    mean = (surf * side).sum(dim=(1, 2)) / n_side
    std = torch.sqrt((((surf - mean[:, None, None]) * side) ** 2).sum(dim=(1, 2)) / n_side).clamp(min=1e-9)
    # local upsampled DFT on [-1, 1] cells around the integer peak (matrix products, no full padding):
    # exp(2 pi i (k + o) f / N) = exp(2 pi i k f / N) exp(2 pi i o f / N), so the per-pair part is a phase
    # ramp on the spectrum (P, N) and the offsets' part a table (F, N) shared by all pairs
    u = int(upsample)
    off = (torch.arange(2 * u + 1, device=cross.device, dtype=torch.float32) - u) / u
    ox = kx[:, None] + off  # (P, F) cells
    oy = ky[:, None] + off
    shifted = cross * _phase_ramp(kx, X)[:, :, None] * _phase_ramp(ky, Y)[:, None, :]
    fine = (_offset_table(X, u, cross.device) @ shifted @ _offset_table(Y, u, cross.device).T).real / (X * Y)
    Fn = fine.shape[-1]
    m = fine.flatten(1).argmax(dim=1)
    a, b = (m // Fn).clamp(1, Fn - 2), (m % Fn).clamp(1, Fn - 2)
    idx = torch.arange(P, device=cross.device)
    c0 = fine[idx, a, b]
    sa = _parabola(fine[idx, a - 1, b], c0, fine[idx, a + 1, b])
    sb = _parabola(fine[idx, a, b - 1], c0, fine[idx, a, b + 1])
    shift = torch.stack([ox[idx, a] + sa / u, oy[idx, b] + sb / u], dim=-1)
    peak = c0
    return shift, peak, (peak - mean) / std


def coarse_yaw_hypotheses(qp: torch.Tensor, rp: torch.Tensor, num: int):
    """The ``num`` highest peaks (P, num) of the polar phase correlation of polar BEVs (P, C, R, S),
    as relative yaws in radians (parabola-refined) and their scores."""
    corr = phase_correlation(qp, rp)  # (P, S); entry k: query yaw of +k sectors relative to the reference
    S = corr.shape[-1]
    is_peak = (corr >= corr.roll(1, -1)) & (corr >= corr.roll(-1, -1))
    score, k = torch.where(is_peak, corr, torch.full_like(corr, -math.inf)).topk(min(num, S), dim=-1)
    cm = torch.gather(corr, 1, (k - 1) % S)
    cp = torch.gather(corr, 1, (k + 1) % S)
    shift = k.float() + _parabola(cm, score, cp)
    return torch.remainder(shift + S / 2, S) * (2 * math.pi / S) - math.pi, score


def _windowed(bev: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Subtract each channel's window-weighted mean, then apply the window (the window's own shape must
    not correlate with itself, which would pull every peak towards zero shift)."""
    mean = (bev * w).sum(dim=(-2, -1), keepdim=True) / w.sum()
    return (bev - mean) * w


def _peak_at(q, r, w, yaw, shift, cfg):
    """Correlation peak of the query moved by (yaw, shift) against the (windowed) reference."""
    return correlation_peak(cross_power(_windowed(warp_bev(q, yaw, shift), w), r, cfg.whiten), cfg.upsample)


def polar_yaw(qp: torch.Tensor, rp: torch.Tensor, whiten: float = 0.5, upsample: int = 20) -> torch.Tensor:
    """Relative yaw (P,) radians of polar BEVs (P, C, R, S) of Cartesian BEVs that share their origin:
    the peak of the polar correlation along sectors (cross-power normalized by its magnitude to the power
    ``whiten``), refined to 1/upsample sector by a local 1D matrix DFT and a parabola."""
    qp = torch.fft.fft(qp.float(), dim=-1)
    rp = torch.fft.fft(rp.float(), dim=-1)
    cross = (torch.conj(qp) * rp).sum(dim=(1, 2))
    cross = cross / (cross.abs() + 1e-8) ** whiten
    S = cross.shape[-1]
    if S % 2 == 0:
        cross[:, S // 2] = 0
    k = torch.fft.ifft(cross, dim=-1).real.argmax(dim=-1).float()
    u = int(upsample)
    off = k[:, None] + (torch.arange(2 * u + 1, device=cross.device, dtype=torch.float32) - u) / u  # (P, F) sectors
    fine = ((cross * _phase_ramp(k, S)) @ _offset_table(S, u, cross.device).T).real  # (P, F)
    m = fine.argmax(dim=1).clamp(1, 2 * u - 1)
    idx = torch.arange(len(m), device=m.device)
    frac = _parabola(fine[idx, m - 1], fine[idx, m], fine[idx, m + 1])
    shift = off[idx, m] + frac / u
    return torch.remainder(shift + S / 2, S) * (2 * math.pi / S) - math.pi


def _relative_pose_chunk(q: torch.Tensor, r_raw: torch.Tensor, num_sectors: int, cfg: PoseConfig):
    P, _, X, Y = q.shape
    w = radial_window(X, Y, cfg.window_taper, q.device)
    r = _windowed(r_raw.float(), w)
    q = q.float()
    idx = torch.arange(P, device=q.device)
    # 1. yaw hypotheses; each gets one translation estimate, the highest peak wins
    rp = cartesian_to_polar(r_raw.float() * w, cfg.num_rings, num_sectors)  # shared by both yaw steps
    qp = cartesian_to_polar(q * w, cfg.num_rings, num_sectors)
    yaw0, _ = coarse_yaw_hypotheses(qp, rp, int(cfg.yaw_hypotheses))
    H = yaw0.shape[1]
    d0, peaks, _ = _peak_at(q.repeat_interleave(H, 0), r.repeat_interleave(H, 0), w, yaw0.flatten(), None, cfg)
    peaks = peaks.view(P, H)
    h = peaks.argmax(dim=1)
    yaw, shift = yaw0[idx, h], d0.view(P, H, 2)[idx, h]
    # 2. alternate: yaw about the common origin (query moved onto the reference's origin), translation at
    # that yaw from the query re-warped by the current estimate (at convergence both windows cover the
    # same ground, so the window does not bias the peak)
    for _ in range(int(cfg.iterations)):
        c, s = torch.cos(yaw), torch.sin(yaw)
        to_origin = torch.stack(
            [c * shift[:, 0] + s * shift[:, 1], -s * shift[:, 0] + c * shift[:, 1]], -1
        )  # R(-yaw) t
        moved = warp_bev(q, torch.zeros_like(yaw), to_origin) * w
        yaw = polar_yaw(cartesian_to_polar(moved, cfg.num_rings, num_sectors), rp, cfg.whiten)
        d, peak, psr = _peak_at(q, r, w, yaw, shift, cfg)
        shift = shift + d
    if int(cfg.iterations) == 0:
        peak, psr = peaks[idx, h], torch.zeros_like(yaw)
    others = peaks.clone()
    others[idx, h] = -math.inf
    second = others.amax(dim=1) if H > 1 else torch.full_like(yaw, -math.inf)
    ratio = torch.where(torch.isfinite(second), peaks[idx, h] / second.clamp(min=1e-6), torch.ones_like(yaw))
    return yaw, shift, peak, psr, ratio


@torch.inference_mode()
def estimate_relative_pose(
    query: torch.Tensor,
    reference: torch.Tensor,
    bev_range: float,
    num_sectors: int,
    cfg: PoseConfig = PoseConfig(),
    chunk: int = 16,
) -> RelativePose:
    """Relative pose ``T_c_q`` of query BEVs (P, C, X, Y) w.r.t. reference (map frame) BEVs (P, C, X, Y).

    ``bev_range``: half side of the BEV square, metres; ``num_sectors``: polar sectors of the coarse
    yaw; pairs are processed ``chunk`` at a time (memory: chunk x hypotheses x yaw steps BEVs).
    """
    if query.shape != reference.shape or query.dim() != 4:
        raise ValueError(
            f"estimate_relative_pose: expected two (P, C, X, Y) BEVs, got {tuple(query.shape)} and {tuple(reference.shape)}"
        )
    P, _, X, Y = query.shape
    parts = [
        _relative_pose_chunk(query[i : i + chunk], reference[i : i + chunk], num_sectors, cfg)
        for i in range(0, P, chunk)
    ]
    yaw, shift, peak, psr, ratio = (torch.cat(x) for x in zip(*parts)) if parts else [torch.zeros(0)] * 5
    t = shift.double() * torch.tensor(
        [2.0 * bev_range / X, 2.0 * bev_range / Y], dtype=torch.float64, device=shift.device
    )
    yaw = wrap_angle(yaw.double())
    return RelativePose(
        yaw=yaw.cpu().numpy(),
        translation=t.reshape(-1, 2).cpu().numpy(),
        peak=peak.double().cpu().numpy(),
        sharpness=psr.double().cpu().numpy(),
        yaw_peak_ratio=ratio.double().cpu().numpy(),
    )


def compose_map_pose(
    map_xy: np.ndarray, map_yaw: np.ndarray, rel_yaw: np.ndarray, rel_t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Map pose of the query from its map frame's pose and ``T_c_q``: (P, 2) metres, (P,) radians in
    (-pi, pi]: ``p_q = p_c + R(psi_c) t``, ``psi_q = psi_c + delta``."""
    c, s = np.cos(map_yaw), np.sin(map_yaw)
    xy = np.stack(
        [map_xy[:, 0] + c * rel_t[:, 0] - s * rel_t[:, 1], map_xy[:, 1] + s * rel_t[:, 0] + c * rel_t[:, 1]], -1
    )
    yaw = wrap_angle(map_yaw + rel_yaw)
    return xy, yaw


def fuse_candidates(
    x: np.ndarray, y: np.ndarray, yaw: np.ndarray, peak: np.ndarray, chosen: np.ndarray, radius: float, beta: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Peak-weighted means (B,) of the candidates' map poses x, y (B, k) metres and yaw (B, k) radians
    (circular mean) over the candidates within ``radius`` of the chosen one (B,) (see :class:`PoseConfig`)."""
    ar = np.arange(len(x))
    d = np.hypot(x - x[ar, chosen][:, None], y - y[ar, chosen][:, None])
    w = np.where(d <= radius, np.exp(beta * (peak - peak[ar, chosen][:, None])), 0.0)
    w /= w.sum(axis=1, keepdims=True)
    fyaw = np.arctan2((w * np.sin(yaw)).sum(axis=1), (w * np.cos(yaw)).sum(axis=1))
    return (w * x).sum(axis=1), (w * y).sum(axis=1), fyaw

"""Chart image -> occupancy grid (paper Section 2, Fig. 1).

The steps, each a function that can be used and tested on its own:

1. :func:`read_image` loads a PNG, JPEG or TIFF with OpenCV (RGB, uint8) and rejects missing,
   empty, truncated or non-image files and images too small to be a chart.
2. :func:`cluster_colors` clusters pixel colours (CIELAB) with k-means (:mod:`maps.kmeans`,
   scikit-learn's algorithm in NumPy, same centres for the same seed), fitted on a seeded
   sample of pixels and then assigning every pixel to its nearest centre. With no
   number given, it starts from :data:`MAX_CLUSTERS` and merges centres that are closer than
   :data:`MERGE_DELTA_E` (so a three-colour chart ends with about three clusters).
3. :func:`pick_water` decides which clusters are water: blue-dominant ones by default, or
   those that match a colour (``water_color``) or the cluster of a pixel the user knows is
   water (``water_pixel``). A two-level black-and-white image is the paper's own clustered
   form and is read directly (:func:`two_level_mask`: white allowed, black forbidden).
   :func:`classify_pixels` then refines the shore pixel by pixel (:func:`blueness` against
   the midpoint of the water and land clusters', within BOUNDARY_BAND_PX of the
   cluster-level shore, and for "mixed" clusters, :func:`find_mixed`, whose colours are
   blends of water and land), so the boundary falls where a soft edge is half way. In
   imagery with a bright shore line (surf, beach), :func:`refine_by_shore_ridge` then puts
   the shore on the water side of that line's crest, read from luma, which JPEG keeps
   sharp while it smears colour (4:2:0 subsampling, coarse quantisation); such an image
   has no ink. :func:`bright_land` then gives back to the land the small islands and capes
   whose colour JPEG erased but whose bright beach still shows in luma.
4. :func:`find_ink` finds the "ink" clusters: not water, thin (they mostly vanish under a
   3 x 3 opening) and unlike every solid cluster: grid lines, soundings, labels, the
   coastline stroke, halos. :func:`clean_mask` decides the ink (:func:`fill_ink`): an
   islet drawn on a chart is ink too (its outline; for 1-2 px all of it), so ink shielded
   from the water on all sides stays land, and the rest takes the class of the nearest
   non-ink pixel, land on a tie (a stroke on the coastline splits down its middle and the
   boundary stays where it was). Then water narrower than :data:`MIN_FEATURE_PX` is
   closed (a 3 x 3 opening of the water; water components holding no full 3 x 3 block
   become land). Cleaning never removes land: an island of one pixel is still an island,
   and closing a narrow channel is the safe error. :func:`keep_clear_ponds` gives back the
   small, clearly blue ponds that lost a core pixel to their soft edge.
5. :func:`load_grid` ties it together with the scale and georeference
   (:mod:`maps.georef`) into a :class:`maps.grid.OccupancyGrid` (which holds the distance to
   land, ``scipy.ndimage.distance_transform_edt``).

Same input and seed give the identical grid. Every bad input raises
:class:`maps.errors.ChartError` naming the file, field or value at fault.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np

from maps.errors import ChartError
from maps.georef import ChartGeoreference, read_chart_georeference
from maps.grid import OccupancyGrid
from maps.kmeans import kmeans

DEFAULT_METERS_PER_PIXEL = 10.0
"""Scale when neither the caller nor a georeference gives one (the paper's 250 px = 2.5 km)."""

MIN_SIDE_PX = 8
"""Smallest chart side in pixels."""

MAX_CLUSTERS = 8
"""k-means clusters fitted when the number is chosen automatically (then merged)."""

MERGE_DELTA_E = 6.0
"""Automatic mode: centres closer than this (CIELAB Delta E) are one colour."""

N_SAMPLE = 20000
"""Pixels sampled (seeded, with replacement) to fit k-means."""

MIN_FEATURE_PX = 3
"""Narrowest channel or pond kept (pixels): water narrower than this is closed, and a water
component survives iff it holds a full MIN_FEATURE_PX x MIN_FEATURE_PX block. Land of any
size is kept."""

INK_SURVIVAL = 0.5
"""A non-water cluster is ink when less than this fraction of its pixels survives a
3 x 3 opening (it is made of lines and strokes 1-2 px wide)."""

INK_MIN_DELTA_E = 20.0
"""An ink cluster's centre is at least this far (CIELAB Delta E) from every solid cluster's."""

MIXED_T = 0.35
MIXED_OFFSET = 0.3
"""A cluster is mixed (a blend of water and land) when its centre projects onto a water-land
segment at t in [MIXED_T, 1 - MIXED_T] within MIXED_OFFSET x the segment's length of it."""

BOUNDARY_BAND_PX = 2
BLUENESS_SIGMA_PX = 1.0
"""Default rule: pixels this close to the cluster-level shore are classified one by one."""

WATER_MATCH_DELTA_E = 20.0
"""With ``water_color`` / ``water_pixel``: clusters within this Delta E of the reference
colour are water (the nearest one always is)."""

_MAGIC = {
    b"\x89PNG\r\n\x1a\n": "PNG",
    b"\xff\xd8\xff": "JPEG",
    b"II*\x00": "TIFF",
    b"MM\x00*": "TIFF",
    b"II+\x00": "TIFF",
    b"MM\x00+": "TIFF",
}


# --- 1. reading ---------------------------------------------------------------------------
def _image_format(data: bytes) -> str | None:
    for magic, name in _MAGIC.items():
        if data.startswith(magic):
            return name
    return None


_DECODER_FAULTS = {
    # libjpeg's warnings for damaged data (the image is then completed with grey or garbage);
    # "N extraneous bytes before marker" (junk after a complete scan) is not among them
    "JPEG": ("premature end", "corrupt jpeg data: bad", "huffman", "invalid",
             "bogus", "unsupported marker", "inconsistent progression", "not enough"),
    "PNG": ("libpng error", "crc error", "not enough image data", "too much image data",
            "incorrect data check", "bad adaptive filter", "decompression error"),
    "TIFF": ("error", "corrupt", "premature", "truncated"),
}


class _DecoderMessages:
    """Capture what the codec libraries under OpenCV print to stderr (file descriptor 2)
    while an image is decoded, so that a warning that means damaged data can be turned
    into an error (harmless warnings are passed on to stderr afterwards). Decoding is serialised
    (the descriptor is the process's); where fd 2 cannot be redirected nothing is captured.
    """

    import threading as _threading

    _lock = _threading.Lock()

    def __init__(self):
        self.text = ""

    def __enter__(self):
        import sys
        import tempfile

        self._lock.acquire()
        self._saved = None
        try:
            sys.stderr.flush()
            self._tmp = tempfile.TemporaryFile()
            self._saved = os.dup(2)
            os.dup2(self._tmp.fileno(), 2)
        except (OSError, ValueError, AttributeError):
            self._saved = None
        return self

    def __exit__(self, *exc):
        try:
            if self._saved is not None:
                os.dup2(self._saved, 2)
                os.close(self._saved)
                self._tmp.seek(0)
                self.text = self._tmp.read().decode("utf-8", "replace")
            if getattr(self, "_tmp", None) is not None:
                self._tmp.close()
        finally:
            self._lock.release()
        return False

    def fault(self, fmt: str) -> str | None:
        """The first captured line that reports damaged `fmt` data, or None."""
        keys = _DECODER_FAULTS.get(fmt, ())
        for line in self.text.splitlines():
            low = line.strip().lower()
            if low and "extraneous bytes" not in low and any(k in low for k in keys):
                return line.strip()
        return None


def read_image(path) -> np.ndarray:
    """Load a chart image: (H, W, 3) uint8 RGB.

    Grey images are expanded to three channels, an alpha channel is dropped, 16-bit
    samples are scaled to 8 bits. Raises ChartError for a missing, empty, unreadable,
    truncated or non-image file and for images smaller than MIN_SIDE_PX on a side.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ChartError(f"chart image {path}: no such file")
    if not os.path.isfile(path):
        raise ChartError(f"chart image {path}: not a file")
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise ChartError(f"chart image {path}: cannot read it ({exc.strerror})") from None
    if not data:
        raise ChartError(f"chart image {path}: the file is empty")
    fmt = _image_format(data)
    if fmt is None:
        raise ChartError(f"chart image {path}: not a PNG, JPEG or TIFF image "
                         f"(starts with {data[:8]!r})")
    # a truncated file decodes partly (or makes the codec print to stderr): check the end
    if fmt == "PNG" and b"IEND" not in data[-64:]:
        raise ChartError(f"chart image {path}: truncated PNG (no IEND chunk at the end)")
    if fmt == "JPEG" and b"\xff\xd9" not in data[-4096:]:
        raise ChartError(f"chart image {path}: truncated JPEG (no end-of-image marker)")
    log = cv2.utils.logging
    old_level = log.getLogLevel()
    log.setLogLevel(log.LOG_LEVEL_ERROR)  # GeoTIFF tags make libtiff warn
    said = _DecoderMessages()
    try:
        with said:
            img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        raise ChartError(f"chart image {path}: cannot decode the {fmt} data "
                         f"({str(exc).strip().splitlines()[-1]})") from None
    finally:
        log.setLogLevel(old_level)
    # a decoder that half-succeeds (libjpeg fills a truncated or damaged scan with grey and
    # only warns) is an error too: its own words name the fault
    fault = said.fault(fmt)
    if fault is not None:
        raise ChartError(f"chart image {path}: corrupt or truncated {fmt} data "
                         f"(the decoder says: {fault})")
    if said.text:
        # a harmless warning (e.g. libpng on a bad ICC profile) goes on to whoever owns the
        # process's stderr: the command line keeps it off the terminal unless -v
        try:
            os.write(2, said.text.encode("utf-8", "replace"))
        except OSError:
            pass
    if img is None or img.size == 0:
        raise ChartError(f"chart image {path}: cannot decode the {fmt} data (corrupt file?)")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise ChartError(f"chart image {path}: {img.dtype} samples are not supported "
                         f"(use 8- or 16-bit)")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise ChartError(f"chart image {path}: {img.shape[2]} channels are not supported")
    H, W = img.shape[:2]
    if min(H, W) < MIN_SIDE_PX:
        raise ChartError(f"chart image {path}: {H}x{W} pixels is too small for a chart "
                         f"(at least {MIN_SIDE_PX}x{MIN_SIDE_PX})")
    return np.ascontiguousarray(img)


# --- 2. clustering ------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ColorClusters:
    """Pixel colours grouped by k-means.

    Attributes:
        labels: (H, W) int32 cluster of every pixel, 0..n_clusters-1.
        centers_lab: (n_clusters, 3) CIELAB centres (L in [0, 100]).
        centers_rgb: (n_clusters, 3) mean RGB (0..255) of the sampled pixels of each cluster.
        fraction: (n_clusters,) share of the image's pixels in each cluster.
        n_fitted: clusters k-means was fitted with (before merging).
    """

    labels: np.ndarray
    centers_lab: np.ndarray
    centers_rgb: np.ndarray
    fraction: np.ndarray
    n_fitted: int

    @property
    def n_clusters(self) -> int:
        return int(self.centers_lab.shape[0])


def rgb_to_lab(rgb) -> np.ndarray:
    """uint8 RGB (..., 3) -> float32 CIELAB (L in [0, 100], a, b about [-128, 127])."""
    rgb = np.asarray(rgb, dtype=np.uint8)
    flat = rgb.reshape(-1, 1, 3).astype(np.float32) / 255.0
    return cv2.cvtColor(flat, cv2.COLOR_RGB2Lab).reshape(rgb.shape)


def _merge_close(centers: np.ndarray, delta: float) -> np.ndarray:
    """Group index of every centre: centres linked by distances < delta share a group."""
    k = len(centers)
    group = np.arange(k)
    d = np.linalg.norm(centers[:, None] - centers[None], axis=-1)
    for i in range(k):
        for j in range(i + 1, k):
            if d[i, j] < delta and group[i] != group[j]:
                group[group == group[j]] = group[i]
    _, group = np.unique(group, return_inverse=True)
    return group


def _nearest(points: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Index of the nearest centre of every point (squared distances in float32)."""
    p = points.astype(np.float32, copy=False)
    c = centers.astype(np.float32)
    d = (c * c).sum(1)[None, :] - 2.0 * (p @ c.T)
    return np.argmin(d, axis=1).astype(np.int32)


def _color_codes(rgb: np.ndarray) -> np.ndarray:
    """(H * W,) int32 colour code of every pixel, R << 16 | G << 8 | B (the pixel's bytes
    reordered B, G, R, 0 by OpenCV and read as one little-endian integer)."""
    bgra = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGRA)
    codes = bgra.view("<i4").reshape(-1)
    return np.bitwise_and(codes, 0xFFFFFF, dtype=np.int32)


def _label_counts(labels: np.ndarray, n: int) -> np.ndarray:
    """np.bincount(labels, minlength=n) (int64), by OpenCV's histogram when the labels fit
    a byte and the counts a float32 exactly."""
    if n > 256 or labels.size >= 1 << 24:
        return np.bincount(labels, minlength=n)
    hist = cv2.calcHist([labels.astype(np.uint8).reshape(1, -1)], [0], None, [256], [0, 256])
    return hist.ravel()[:max(n, int(labels.max()) + 1 if labels.size else 0)].astype(np.int64)


def cluster_colors(rgb, n_clusters: int | None = None, *, rng: np.random.Generator
                   ) -> ColorClusters:
    """Cluster the colours of an (H, W, 3) uint8 RGB image with k-means.

    Args:
        rgb: the image.
        n_clusters: number of clusters (2..32); None chooses it: MAX_CLUSTERS are fitted and
            centres closer than MERGE_DELTA_E merged.
        rng: draws the pixel sample and k-means' seed.
    """
    from threadpoolctl import threadpool_limits

    rgb = np.asarray(rgb, dtype=np.uint8)
    H, W = rgb.shape[:2]
    n_px = H * W
    flat = rgb.reshape(-1, 3)
    codes = _color_codes(rgb)
    idx = rng.integers(0, n_px, size=min(N_SAMPLE, n_px))
    sample_rgb = flat[idx]
    sample = rgb_to_lab(sample_rgb)
    n_distinct = len(np.unique(codes[idx]))
    k = MAX_CLUSTERS if n_clusters is None else int(n_clusters)
    k = max(1, min(k, n_distinct))
    km_seed = int(rng.integers(0, 2**31 - 1))
    if k == 1:
        centers = sample.mean(0, keepdims=True)
    else:
        with threadpool_limits(1, user_api="blas"):  # a 20k-point fit: threads only add overhead
            centers = kmeans(sample, k, n_init=2, max_iter=100, seed=km_seed)
    group = np.zeros(len(centers), dtype=np.int64)
    if n_clusters is None and len(centers) > 1:
        group = _merge_close(centers, MERGE_DELTA_E)
    elif len(centers) > 1:
        group = np.arange(len(centers))
    # every pixel to its nearest centre, computed once per distinct colour
    present = np.zeros(1 << 24, dtype=bool)
    present[codes] = True
    ucodes = np.flatnonzero(present)
    urgb = np.stack([(ucodes >> 16) & 255, (ucodes >> 8) & 255, ucodes & 255], -1)
    lut = np.zeros(1 << 24, dtype=np.int32)
    lut[ucodes] = group[_nearest(rgb_to_lab(urgb.astype(np.uint8)), centers)]
    labels = lut[codes]
    n_groups = int(group.max()) + 1
    sample_labels = labels[idx]
    counts = _label_counts(labels, n_groups)
    centers_lab = np.zeros((n_groups, 3))
    centers_rgb = np.zeros((n_groups, 3))
    for g in range(n_groups):
        sel = sample_labels == g
        if sel.any():
            centers_lab[g] = sample[sel].mean(0)
            centers_rgb[g] = sample_rgb[sel].mean(0)
        else:  # a merged group that the sample missed (tiny): use its fitted centre
            centers_lab[g] = centers[group == g].mean(0)
            centers_rgb[g] = lab_to_rgb(centers_lab[g])
    return ColorClusters(labels=labels.reshape(H, W), centers_lab=centers_lab,
                         centers_rgb=centers_rgb, fraction=counts / n_px, n_fitted=len(centers))


def lab_to_rgb(lab) -> np.ndarray:
    """CIELAB (..., 3) -> RGB (..., 3) floats in 0..255."""
    lab = np.asarray(lab, dtype=np.float32)
    out = cv2.cvtColor(lab.reshape(-1, 1, 3), cv2.COLOR_Lab2RGB).reshape(lab.shape)
    return np.clip(out * 255.0, 0, 255).astype(float)


# --- 3. which clusters are water -----------------------------------------------------------
def is_blue_dominant(rgb) -> np.ndarray:
    """Water colour by default: blue well above red and not below green (cyan and teal
    count, grey, magenta, buff and green do not). rgb (..., 3) in 0..255 -> bool (...)."""
    rgb = np.asarray(rgb, dtype=float)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (b - r >= 15.0) & (b >= g - 10.0)


def parse_color(value, field: str = "water_color") -> np.ndarray:
    """An RGB colour from "#rrggbb", "r,g,b" or a sequence of three 0..255 numbers."""
    if isinstance(value, str):
        s = value.strip()
        try:
            if s.startswith("#") and len(s) == 7:
                vals = [int(s[i:i + 2], 16) for i in (1, 3, 5)]
            else:
                vals = [float(v) for v in s.split(",")]
        except ValueError:
            raise ChartError(f"{field} {value!r}: expected '#rrggbb' or 'r,g,b'") from None
    else:
        try:
            vals = [float(v) for v in value]
        except (TypeError, ValueError):
            raise ChartError(f"{field} {value!r}: expected three numbers 0..255") from None
    arr = np.asarray(vals, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or arr.min() < 0 or arr.max() > 255:
        raise ChartError(f"{field} {value!r}: expected three numbers 0..255 (R, G, B)")
    return arr


def pick_water(clusters: ColorClusters, *, water_color=None, water_pixel=None) -> np.ndarray:
    """Which clusters are water: (n_clusters,) bool.

    Default: blue-dominant centres (:func:`is_blue_dominant`). ``water_color`` (RGB) or
    ``water_pixel`` ((row, col) of a pixel known to be water) instead: the cluster nearest
    that colour (or the pixel's own cluster) and every cluster within WATER_MATCH_DELTA_E of
    it are water.
    """
    if water_color is not None and water_pixel is not None:
        raise ChartError("give water_color or water_pixel, not both")
    if water_pixel is not None:
        H, W = clusters.labels.shape
        try:
            r, c = (int(v) for v in water_pixel)
        except (TypeError, ValueError):
            raise ChartError(f"water_pixel {water_pixel!r}: expected (row, col)") from None
        if not (0 <= r < H and 0 <= c < W):
            raise ChartError(f"water_pixel (row {r}, col {c}) is outside the {H}x{W} chart")
        ref_cluster = int(clusters.labels[r, c])
        ref = clusters.centers_lab[ref_cluster]
    elif water_color is not None:
        rgb = parse_color(water_color)
        ref = rgb_to_lab(np.round(rgb).astype(np.uint8)[None])[0].astype(float)
        ref_cluster = int(np.argmin(np.linalg.norm(clusters.centers_lab - ref, axis=1)))
    else:
        return is_blue_dominant(clusters.centers_rgb)
    water = np.linalg.norm(clusters.centers_lab - ref, axis=1) <= WATER_MATCH_DELTA_E
    water[ref_cluster] = True
    return water


def two_level_mask(rgb) -> np.ndarray | None:
    """The paper's clustered form: a grey image with at most two levels -> free mask (the
    brighter level allowed; one level: allowed iff >= 128). None for any other image."""
    rgb = np.asarray(rgb)
    g = rgb[..., 0]
    if not (np.array_equal(g, rgb[..., 1]) and np.array_equal(g, rgb[..., 2])):
        return None
    lo, hi = int(g.min()), int(g.max())
    if lo == hi:
        return np.full(g.shape, lo >= 128)
    if not np.all((g == lo) | (g == hi)):
        return None
    return g == hi


# --- 4. cleaning ---------------------------------------------------------------------------
_K3 = np.ones((3, 3), np.uint8)


def cluster_survival(clusters: ColorClusters) -> np.ndarray:
    """(n_clusters,) share of each cluster's pixels that survives a 3 x 3 opening (1 for a
    solid region, near 0 for lines and strokes 1-2 px wide)."""
    k = clusters.n_clusters
    out = np.ones(k)
    labels = clusters.labels
    n = np.bincount(labels.ravel(), minlength=k)
    if k > 255:  # one opening per cluster
        for j in range(k):
            m = (labels == j).astype(np.uint8)
            if n[j]:
                out[j] = cv2.morphologyEx(m, cv2.MORPH_OPEN, _K3).sum() / int(n[j])
        return out
    # all clusters at once: a pixel survives cluster j's 3 x 3 opening iff some 3 x 3
    # window around it (within the image) is all j, and then it is j itself; so the
    # survivors of every cluster are the pixels near a uniform window (the window's
    # minimum label equals its maximum: erosion and dilation of the labels, the image's
    # outside ignored as OpenCV's opening ignores it)
    lab8 = labels.astype(np.uint8)
    uniform = (cv2.erode(lab8, _K3) == cv2.dilate(lab8, _K3)).astype(np.uint8)
    kept = cv2.dilate(uniform, _K3).astype(bool)
    survived = np.bincount(labels[kept], minlength=k)
    for j in range(k):
        if n[j]:
            out[j] = int(survived[j]) / int(n[j])
    return out


def find_mixed(clusters: ColorClusters, water: np.ndarray, survival: np.ndarray) -> np.ndarray:
    """Mixed clusters, (n_clusters,) bool: colours between a water and a land cluster (the
    soft rim of a shore, JPEG bleeding), whose pixels are then classified one by one.

    A cluster is mixed when its centre lies near the segment joining a solid water centre
    and a solid land centre (other than itself): projection t in [MIXED_T, 1 - MIXED_T],
    distance from the segment below MIXED_OFFSET times its length. The largest water and
    the largest land cluster are never mixed.
    """
    water = np.asarray(water, dtype=bool)
    k = clusters.n_clusters
    mixed = np.zeros(k, dtype=bool)
    if water.all() or not water.any():
        return mixed
    c = clusters.centers_lab
    solid = survival >= INK_SURVIVAL
    keep = {int(np.argmax(np.where(water, clusters.fraction, -1))),
            int(np.argmax(np.where(~water, clusters.fraction, -1)))}
    for j in range(k):
        if j in keep:
            continue
        for a in np.flatnonzero(water & solid):
            for b in np.flatnonzero(~water & solid):
                if j in (a, b):
                    continue
                d = c[b] - c[a]
                L2 = float(d @ d)
                if L2 == 0.0:
                    continue
                v = c[j] - c[a]
                t = float(v @ d) / L2
                off = float(np.linalg.norm(v - t * d))
                if MIXED_T <= t <= 1.0 - MIXED_T and off <= MIXED_OFFSET * np.sqrt(L2):
                    mixed[j] = True
    return mixed


def find_ink(clusters: ColorClusters, water: np.ndarray, survival: np.ndarray | None = None,
             mixed: np.ndarray | None = None) -> np.ndarray:
    """Ink clusters, (n_clusters,) bool: not water, not mixed, thin (less than INK_SURVIVAL
    of their pixels survive a 3 x 3 opening) and unlike every solid cluster (at least
    INK_MIN_DELTA_E away). If no solid land cluster is left, none is ink (the land itself is
    then made of thin pieces)."""
    water = np.asarray(water, dtype=bool)
    k = clusters.n_clusters
    if survival is None:
        survival = cluster_survival(clusters)
    if mixed is None:
        mixed = np.zeros(k, dtype=bool)
    thin = (~water) & (~mixed) & (survival < INK_SURVIVAL) & (clusters.fraction > 0)
    solid = (~thin) & (~mixed) & (clusters.fraction > 0)
    if not (solid & ~water).any():
        return np.zeros(k, dtype=bool)
    # ink looks like neither water nor land (black, grey, magenta, halos of those); a thin
    # cluster close to a solid one is texture or a blend and keeps its colour's verdict
    d = np.linalg.norm(clusters.centers_lab[:, None] - clusters.centers_lab[solid][None], axis=-1)
    return thin & (d.min(axis=1) >= INK_MIN_DELTA_E)


def blueness(rgb) -> np.ndarray:
    """Blue over the mean of red and green, (..., 3) RGB -> (...)."""
    rgb = np.asarray(rgb, dtype=np.float32)
    return rgb[..., 2] - 0.5 * (rgb[..., 0] + rgb[..., 1])


SHORE_RIDGE_MIN_LUMA = 4.0
"""Imagery with a bright shore line (surf, beach): the brighter of the median lumas one
pixel either side of the shore must exceed the brighter of those three pixels into water and
into land by this much (0..255) for :func:`refine_by_shore_ridge` to act."""

SHORE_RIDGE_BAND_PX = 2
SHORE_LUMA_SIGMA_PX = 0.7
SHORE_NORMAL_SIGMA_PX = 1.5
SHORE_BLUENESS_WEIGHT = 1.0
SHORE_SCORE_OFFSET = 0.1
"""Shore-ridge refinement: pixels within SHORE_RIDGE_BAND_PX of the shore are re-decided from
the luma slope along the shore normal (luma smoothed by SHORE_LUMA_SIGMA_PX, the normal from
blueness smoothed by SHORE_NORMAL_SIGMA_PX) plus SHORE_BLUENESS_WEIGHT x the blueness margin;
water needs a score above SHORE_SCORE_OFFSET (the crest lies on the land's first pixel, the
beach: a pixel with a flat slope and a middling colour is land). IoU is flat within about
0.002 for weight 0.5..1.5, luma sigma 0.5..0.9, normal sigma 1..2.5, band 2..3 px and offset
0.1..0.2, on the test charts and on imagery of other coasts."""


def shore_luma_profile(luma: np.ndarray, water: np.ndarray, max_px: int = 3) -> dict:
    """Median luma at signed distances from the shore of `water`: +d = d-th pixel into the
    water, -d into the land (d = 1..max_px); NaN where fewer than 20 pixels lie there."""
    w8 = np.asarray(water, dtype=np.uint8)
    dw = np.round(cv2.distanceTransform(w8, cv2.DIST_L2, 3))
    dl = np.round(cv2.distanceTransform(1 - w8, cv2.DIST_L2, 3))
    sd = np.where(w8 > 0, dw, -dl).astype(np.int32)
    # the pixels within max_px of the shore, then each distance's median among them (the
    # same pixels, so the same medians)
    band = np.flatnonzero((sd >= -max_px) & (sd <= max_px))
    sd_band = sd.ravel()[band]
    luma_band = np.asarray(luma).ravel()[band]
    out = {}
    for d in [*range(-max_px, 0), *range(1, max_px + 1)]:
        sel = sd_band == d
        out[d] = float(np.median(luma_band[sel])) if sel.sum() >= 20 else float("nan")
    return out


def refine_by_shore_ridge(rgb, water: np.ndarray, beta: np.ndarray, beta_mid: float,
                          beta_span: float) -> tuple[np.ndarray, float | None]:
    """Put the shore on the crest of a bright shore line (imagery: surf, beach).

    JPEG keeps luma at full resolution but smears colour (4:2:0 subsampling, coarse
    quantisation in 16 x 16 blocks), so a shore found from blueness alone wanders by a pixel
    or two and thin islands and channels shrink. Where the image shows a bright line along
    the shore of `water` (:func:`shore_luma_profile`: the brighter of the pixels one either
    side of the shore is at least SHORE_RIDGE_MIN_LUMA above the brighter of those three in;
    a dark coastline stroke or a plain dark-to-bright step does not count), every pixel
    within SHORE_RIDGE_BAND_PX of the shore is water iff luma falls towards the water (the
    water side of the crest; "towards the water" is up the gradient of `beta`, the smoothed
    blueness), plus a blueness term: water iff
    -dY/dn / ridge + SHORE_BLUENESS_WEIGHT (beta - beta_mid) / beta_span > SHORE_SCORE_OFFSET.
    Returns (mask, ridge height in luma levels), or (`water` unchanged, None) when there is
    no such line (printed charts: their coastline stroke is dark).
    """
    water = np.asarray(water, dtype=bool)
    if water.all() or not water.any() or beta_span <= 0:
        return water, None
    Y = cv2.cvtColor(np.asarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2GRAY).astype(np.float32)
    prof = shore_luma_profile(Y, water)
    ridge = max(prof[1], prof[-1]) - max(prof[3], prof[-3])
    if not (np.isfinite(ridge) and ridge >= SHORE_RIDGE_MIN_LUMA):
        return water, None
    Ys = cv2.GaussianBlur(Y, (0, 0), SHORE_LUMA_SIGMA_PX, borderType=cv2.BORDER_REPLICATE)
    bn = cv2.GaussianBlur(beta, (0, 0), SHORE_NORMAL_SIGMA_PX, borderType=cv2.BORDER_REPLICATE)
    gyr, gyc = np.gradient(Ys)
    gbr, gbc = np.gradient(bn)
    dYdn = (gyr * gbr + gyc * gbc) / (np.hypot(gbr, gbc) + 1e-6)
    score = -dYdn / ridge + SHORE_BLUENESS_WEIGHT * (beta - beta_mid) / beta_span
    n = 2 * SHORE_RIDGE_BAND_PX + 1
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (n, n))
    w8 = water.astype(np.uint8)
    band = cv2.dilate(w8, k).astype(bool) & cv2.dilate(1 - w8, k).astype(bool)
    out = water.copy()
    out[band] = score[band] > SHORE_SCORE_OFFSET
    return out, float(ridge)


def blueness_levels(clusters: ColorClusters, water: np.ndarray, mixed: np.ndarray,
                    ink: np.ndarray) -> tuple[float, float] | None:
    """(water, land) :func:`blueness` of the solid (neither mixed nor ink) water and land
    clusters, fraction-weighted; None when either kind has no solid cluster."""
    pure = ~mixed & ~ink & (clusters.fraction > 0)
    if not (pure & water).any() or not (pure & ~water).any():
        return None
    beta = blueness(clusters.centers_rgb)
    f = clusters.fraction
    return (float(np.average(beta[pure & water], weights=f[pure & water])),
            float(np.average(beta[pure & ~water], weights=f[pure & ~water])))


def pixel_blueness(rgb) -> np.ndarray:
    """(H, W) float32 :func:`blueness` of every pixel, Gaussian-smoothed by
    BLUENESS_SIGMA_PX (JPEG noise is blocky: average it a little)."""
    beta = blueness(np.asarray(rgb, dtype=np.uint8))
    if BLUENESS_SIGMA_PX > 0:
        beta = cv2.GaussianBlur(beta, (0, 0), BLUENESS_SIGMA_PX, borderType=cv2.BORDER_REPLICATE)
    return beta


def classify_pixels(rgb, clusters: ColorClusters, water: np.ndarray, mixed: np.ndarray,
                    ink: np.ndarray, *, by_blueness: bool = True, beta=None) -> np.ndarray:
    """Raw water mask, (H, W) bool: the water flag of each pixel's cluster, refined pixel by
    pixel where clusters blur into each other.

    With ``by_blueness`` (the default blue-water rule), every non-ink pixel within
    BOUNDARY_BAND_PX of the cluster-level water/land boundary, and every pixel of a mixed
    cluster, is water iff its :func:`blueness` is above the midpoint of the solid water and
    solid land clusters' (fraction-weighted): the shore falls where the colour is half way
    between water and land, whatever the cluster boundaries. Otherwise (a user-given water
    colour or pixel) only the pixels of mixed clusters are refined, each taking the flag of
    the nearest (CIELAB) centre that is neither mixed nor ink. ``beta``: the image's
    :func:`pixel_blueness` when the caller has it already.
    """
    raw = water[clusters.labels]
    pure = ~mixed & ~ink & (clusters.fraction > 0)
    if not (pure & water).any() or not (pure & ~water).any():
        return raw
    rgb = np.asarray(rgb, dtype=np.uint8)
    if by_blueness:
        bw, bl = blueness_levels(clusters, water, mixed, ink)
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                                      (2 * BOUNDARY_BAND_PX + 1, 2 * BOUNDARY_BAND_PX + 1))
        w8 = raw.astype(np.uint8)
        band = cv2.dilate(w8, k).astype(bool) & cv2.dilate(1 - w8, k).astype(bool)
        sel = (band | mixed[clusters.labels]) & ~ink[clusters.labels]
        beta_px = pixel_blueness(rgb) if beta is None else beta
        raw[sel] = beta_px[sel] > 0.5 * (bw + bl)
        return raw
    if not mixed.any():
        return raw
    sel = mixed[clusters.labels]
    cand = np.flatnonzero(pure)
    lab = rgb_to_lab(rgb[sel][None])[0]
    raw[sel] = water[cand[_nearest(lab, clusters.centers_lab[cand])]]
    return raw


_AXES4 = ((1, 0), (-1, 0), (0, 1), (0, -1))

INK_LINE_PX = 2
"""An ink pixel shielded from the water on all four sides is still given to the water when a
straight ink line of its colour leaves it into the water for at least this many pixels with
non-ink water beside the whole run, and no tip of ink flanks it (a grid line, two crossing,
a grid line meeting the coastline stroke)."""


def fill_ink(water: np.ndarray, ink: np.ndarray, labels: np.ndarray | None = None
             ) -> np.ndarray:
    """Decide every ink pixel, conservatively: ink is not land, but an islet drawn on a
    chart *is* ink (its outline, and for an islet of 1-2 px all of it), so ink goes to the
    water only where it cannot be one.

    An ink pixel is land when it is *shielded*: each of its four neighbours is non-ink land,
    ink of its own colour (``labels``, the cluster of every pixel; None: any ink counts as
    one colour), ink of another colour that does not touch non-ink water, or outside the
    image. A coastline stroke's land half, the outline of an island and the whole of an
    islet drawn as a blob of stroke are shielded: the islet is kept. The one exception is a
    pixel from which a straight one-colour ink line runs INK_LINE_PX or more into the water
    with non-ink water beside the whole run, not flanked by a tip of ink (an arm of an
    islet's blob): grid lines, their crossings and where they meet the coastline stroke.
    Every other ink pixel (on the water's face of a stroke, text, a grid line) takes the
    class of the nearest non-ink pixel, land on a tie, so a stroke centred on the shore
    splits down its middle and the shore does not move.
    """
    water = np.asarray(water, dtype=bool)
    ink = np.asarray(ink, dtype=bool)
    if not ink.any() or ink.all():
        return water.copy()
    water_px = water & ~ink
    land_px = ~water & ~ink
    # every rule looks at most P pixels away along each axis: read the neighbours of the
    # ink pixels only, from copies padded with the outside's value (ink is a few per cent
    # of a chart; the same tests as on whole shifted images, pixel by pixel)
    P = max(2, INK_LINE_PX)
    H, W = water.shape
    Wp = W + 2 * P
    lab_p = np.full((H + 2 * P, Wp), -2, np.int32)
    if labels is None:
        lab_p[P:P + H, P:P + W] = np.where(ink, 0, -1)
    else:
        lab_p[P:P + H, P:P + W] = np.where(ink, np.asarray(labels), -1)
    water_p = np.zeros((H + 2 * P, Wp), bool)
    water_p[P:P + H, P:P + W] = water_px
    ink_p = np.zeros((H + 2 * P, Wp), bool)
    ink_p[P:P + H, P:P + W] = ink
    at = np.flatnonzero(ink_p)  # the ink pixels, as flat indices of the padded images
    lab_f, water_f, ink_f = lab_p.ravel(), water_p.ravel(), ink_p.ravel()
    own = lab_f[at]

    def nb(flat, dr, dc):
        return flat[at + (dr * Wp + dc)]

    touch = np.zeros(at.size, bool)
    for dr, dc in _AXES4:
        touch |= nb(water_f, dr, dc)
    facing_p = np.zeros(ink_f.size, bool)  # ink on the water's face
    facing_p[at[touch]] = True
    shielded = ~touch
    for dr, dc in _AXES4:
        other = nb(lab_f, dr, dc) != own
        shielded &= ~(nb(facing_p, dr, dc) & other)
    del facing_p
    # the exception: a one-colour 1-px line leaving the pixel into the water (ink of its
    # colour INK_LINE_PX along one direction with non-ink water beside it all the way), the
    # pixel not flanked by a tip of ink (an islet drawn as a blob of stroke has its arms end
    # one pixel out: such a flank is ink with non-ink water beyond it)
    for dr0, dc0 in _AXES4:
        run = np.ones(at.size, bool)
        for k in range(1, INK_LINE_PX + 1):
            run &= nb(lab_f, k * dr0, k * dc0) == own
            for side in (1, -1):
                run &= nb(water_f, k * dr0 + side * dc0, k * dc0 + side * dr0)
        for side in (1, -1):
            ar, ac = side * dc0, side * dr0  # the flank across the line
            tip = nb(ink_f, ar, ac) & nb(water_f, 2 * ar, 2 * ac)
            run &= ~tip
        shielded &= ~run
    del lab_p, water_p, ink_p, lab_f, water_f, ink_f
    rows, cols = np.divmod(at, Wp)
    rows -= P
    cols -= P
    far = np.float32(1e9)
    d_water = (cv2.distanceTransform((~water_px).astype(np.uint8), cv2.DIST_L2,
                                     cv2.DIST_MASK_PRECISE) if water_px.any()
               else np.full(water.shape, far, np.float32))
    d_land = (cv2.distanceTransform((~land_px).astype(np.uint8), cv2.DIST_L2,
                                    cv2.DIST_MASK_PRECISE) if land_px.any()
              else np.full(water.shape, far, np.float32))
    decided = ~shielded & (d_water[rows, cols] < d_land[rows, cols])
    # the outermost rows and columns (a neat line, a frame) hide what lies under them and
    # have no outer neighbour to judge by: ink there is water only where the pixel just
    # inside it is non-ink water
    if H > 2 and W > 2:
        edge = (rows == 0) | (rows == H - 1) | (cols == 0) | (cols == W - 1)
        if edge.any():
            ri = np.clip(rows[edge], 1, H - 2)
            ci = np.clip(cols[edge], 1, W - 2)
            decided[edge] = water_px[ri, ci]
    out = water.copy()
    out[rows, cols] = decided
    return out


def drop_narrow_components(mask: np.ndarray, *, connectivity: int,
                           min_feature_px: int = MIN_FEATURE_PX) -> np.ndarray:
    """Remove the True components of `mask` holding no full min_feature_px square."""
    m = np.asarray(mask, dtype=np.uint8)
    if min_feature_px <= 1 or not m.any():
        return m.astype(bool)
    n, lab = cv2.connectedComponents(m, connectivity=connectivity)
    core = cv2.erode(m, np.ones((min_feature_px, min_feature_px), np.uint8),
                     borderType=cv2.BORDER_REPLICATE)
    keep = np.zeros(n, dtype=bool)
    keep[lab[core.astype(bool)]] = True
    keep[0] = False
    return keep[lab]


def clean_mask(water, ink=None, *, min_feature_px: int = MIN_FEATURE_PX,
               ink_labels=None) -> np.ndarray:
    """Clean a raw water mask; it only ever turns water into land.

    Ink pixels are decided by :func:`fill_ink` (``ink_labels``: the colour cluster of every
    pixel). Then the water is opened with a min_feature_px square (water parts narrower
    than that: channels, slivers, become land; the outline of wider water is kept exactly)
    and water components (4-connected) holding no full min_feature_px square (specks,
    ponds too small to hold the square) become land. Land is never removed: an island of
    one pixel stays an island, and a channel too narrow to keep is closed (the safe error).
    """
    water = np.asarray(water, dtype=bool)
    if ink is not None:
        water = fill_ink(water, ink, ink_labels)
    if min_feature_px > 1:
        k = np.ones((min_feature_px, min_feature_px), np.uint8)
        water = cv2.morphologyEx(water.astype(np.uint8), cv2.MORPH_OPEN, k,
                                 borderType=cv2.BORDER_REPLICATE).astype(bool)
    return drop_narrow_components(water, connectivity=4, min_feature_px=min_feature_px)


BRIGHT_LAND_LEVEL = 0.8
BRIGHT_LAND_MIN_PX = 2.0
BRIGHT_LAND_GROW_PX = 1
"""Imagery with a bright shore line: a water pixel BRIGHT_LAND_MIN_PX or more from land whose
smoothed luma reaches BRIGHT_LAND_LEVEL of the way from the luma three pixels off the shore
to the shore line's (:func:`shore_luma_profile`) is land (:func:`bright_land`)."""


def bright_land(rgb, water: np.ndarray) -> np.ndarray:
    """The water pixels of `water` that imagery's luma says are land, (H, W) bool.

    Heavy JPEG keeps luma sharp and flattens colour over 16 x 16 px blocks, so a small
    island or a narrow cape can lose its colour entirely and be read as water, while its
    bright beach or surf still shows (measured on the test imagery: water three or more
    pixels from land never comes near the shore line's brightness). A pixel of `water` at
    least BRIGHT_LAND_MIN_PX from its land whose luma (smoothed by SHORE_LUMA_SIGMA_PX) is
    at least BRIGHT_LAND_LEVEL of the way from the brighter of the median lumas three pixels
    into water and into land up to the brighter of those one pixel either side of the shore
    is land. Only for images with a bright shore line (:func:`refine_by_shore_ridge`).
    """
    water = np.asarray(water, dtype=bool)
    if water.all() or not water.any():
        return np.zeros_like(water)
    Y = cv2.cvtColor(np.asarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2GRAY).astype(np.float32)
    prof = shore_luma_profile(Y, water)
    crest, base = max(prof[1], prof[-1]), max(prof[3], prof[-3])
    if not (np.isfinite(crest) and np.isfinite(base)) or crest <= base:
        return np.zeros_like(water)
    level = base + BRIGHT_LAND_LEVEL * (crest - base)
    Ys = cv2.GaussianBlur(Y, (0, 0), SHORE_LUMA_SIGMA_PX, borderType=cv2.BORDER_REPLICATE)
    d = cv2.distanceTransform(water.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    out = water & (d >= BRIGHT_LAND_MIN_PX) & (Ys >= level)
    if BRIGHT_LAND_GROW_PX > 0 and out.any():
        n = 2 * int(BRIGHT_LAND_GROW_PX) + 1
        k = cv2.getStructuringElement(cv2.MORPH_CROSS, (n, n))
        out = cv2.dilate(out.astype(np.uint8), k).astype(bool) & water
    return out


POND_MIN_BLUENESS = 0.25
"""A small pond kept by :func:`keep_clear_ponds` peaks at least this fraction of the way from
the land/water blueness midpoint to the water clusters' blueness."""


def keep_clear_ponds(raw: np.ndarray, free: np.ndarray, beta: np.ndarray, beta_mid: float,
                     beta_water: float, *, min_feature_px: int = MIN_FEATURE_PX) -> np.ndarray:
    """Give back the small, clearly blue water bodies that cleaning dropped.

    A pond min_feature_px wide has a soft edge all round; losing one pixel of its core to
    the blend drops it in :func:`clean_mask` (no full min_feature_px square left). A
    4-connected water component of `raw` that the cleaned `free` mask lost entirely comes
    back (as in `raw`) when it has at least min_feature_px**2 pixels, a full 2 x 2 block,
    a pixel whose `beta` (smoothed :func:`blueness`) is at least POND_MIN_BLUENESS of the way
    from `beta_mid` to `beta_water`, and does not touch the water of `free` (no merging).
    """
    raw = np.asarray(raw, dtype=bool)
    free = np.asarray(free, dtype=bool)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(raw.astype(np.uint8), connectivity=4)
    if n <= 1:
        return free
    core = cv2.erode(raw.astype(np.uint8), np.ones((2, 2), np.uint8), anchor=(0, 0),
                     borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    ok = stats[:, cv2.CC_STAT_AREA] >= min_feature_px ** 2
    has_core = np.zeros(n, dtype=bool)
    has_core[lab[core]] = True
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    near_free = cv2.dilate(free.astype(np.uint8), cross).astype(bool)
    touches = np.zeros(n, dtype=bool)
    touches[lab[near_free & raw]] = True
    ok &= has_core & ~touches
    ok[0] = False
    if not ok.any():
        return free
    # the peak blueness of the components still in question only (a maximum is exact)
    sel = ok[lab]
    peak = np.full(n, -np.inf)
    np.maximum.at(peak, lab[sel], np.asarray(beta, dtype=float)[sel])
    ok &= peak >= beta_mid + POND_MIN_BLUENESS * (beta_water - beta_mid)
    return free | ok[lab] if ok.any() else free


# --- 5. the whole chart --------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ChartClassification:
    """How a chart image became a free mask.

    Attributes:
        free: (H, W) bool, the cleaned mask (True = water, allowed).
        raw_water: (H, W) bool, water from the cluster colours and the pixel-by-pixel
            shore steps (imagery: the shore ridge, :func:`bright_land`), before cleaning.
        two_level: True when the image was read directly as black (forbidden) / white.
        clusters: the colour clusters (None for a two-level image).
        water_clusters, ink_clusters, mixed_clusters: (n_clusters,) bool (None for a
            two-level image).
        shore_ridge_luma: height (luma levels) of the bright shore line the shore was put
            on (:func:`refine_by_shore_ridge`), None when there was none. With a ridge
            (imagery) no cluster counts as ink: ``ink_clusters`` is all False.
    """

    free: np.ndarray
    raw_water: np.ndarray
    two_level: bool
    clusters: ColorClusters | None = None
    water_clusters: np.ndarray | None = None
    ink_clusters: np.ndarray | None = None
    mixed_clusters: np.ndarray | None = None
    shore_ridge_luma: float | None = None


def classify_chart(rgb, *, n_clusters=None, water_color=None, water_pixel=None,
                   rng: np.random.Generator) -> ChartClassification:
    """Steps 2-4 on an (H, W, 3) uint8 RGB image."""
    if n_clusters is not None:
        if isinstance(n_clusters, bool) or not isinstance(n_clusters, (int, np.integer)) \
                or not 2 <= int(n_clusters) <= 32:
            raise ChartError(f"n_clusters must be an integer in 2..32 (or None), "
                             f"got {n_clusters!r}")
    rgb = np.asarray(rgb, dtype=np.uint8)
    if water_color is None and water_pixel is None:
        direct = two_level_mask(rgb)
        if direct is not None:
            return ChartClassification(free=clean_mask(direct), raw_water=direct,
                                       two_level=True)
    clusters = cluster_colors(rgb, n_clusters, rng=rng)
    water = pick_water(clusters, water_color=water_color, water_pixel=water_pixel)
    survival = cluster_survival(clusters)
    mixed = find_mixed(clusters, water, survival)
    ink = find_ink(clusters, water, survival, mixed)
    by_blueness = water_color is None and water_pixel is None
    levels = blueness_levels(clusters, water, mixed, ink) if by_blueness else None
    beta = pixel_blueness(rgb) if levels is not None else None
    raw = classify_pixels(rgb, clusters, water, mixed, ink, by_blueness=by_blueness, beta=beta)
    ridge = None
    if levels is not None:
        bw, bl = levels
        raw, ridge = refine_by_shore_ridge(rgb, raw, beta, 0.5 * (bw + bl), bw - bl)
    if ridge is not None:
        # imagery: a bright shore line, no ink; a "thin" cluster there is the blend along
        # the shore, already decided pixel by pixel
        ink = np.zeros_like(ink)
        raw = raw & ~bright_land(rgb, raw)
    free = clean_mask(raw, ink[clusters.labels] if ink.any() else None,
                      ink_labels=clusters.labels)
    if levels is not None:
        free = keep_clear_ponds(raw, free, beta, 0.5 * (bw + bl), bw)
    return ChartClassification(free=free, raw_water=raw, two_level=False, clusters=clusters,
                               water_clusters=water, ink_clusters=ink, mixed_clusters=mixed,
                               shore_ridge_luma=ridge)


@dataclass(frozen=True, eq=False)
class LoadedChart:
    """A chart file turned into an occupancy grid, with how it was done.

    Attributes:
        grid: the occupancy grid.
        path: the image file.
        classification: the clustering and cleaning (see :class:`ChartClassification`).
        georeference: what the world file / GeoTIFF tags said, or None.
        scale_source: where meters_per_pixel came from: "given", "georeference", "default".
        seed: the seed of the pixel sample and k-means.
    """

    grid: OccupancyGrid
    path: str
    classification: ChartClassification
    georeference: ChartGeoreference | None
    scale_source: str
    seed: int


def _check_scale(meters_per_pixel) -> float | None:
    if meters_per_pixel is None:
        return None
    try:
        res = float(meters_per_pixel)
    except (TypeError, ValueError):
        raise ChartError(f"meters_per_pixel must be a number > 0, got {meters_per_pixel!r}") \
            from None
    if not (np.isfinite(res) and res > 0):
        raise ChartError(f"meters_per_pixel must be a finite number > 0, got {meters_per_pixel!r}")
    return res


def _describe_colors(clusters: ColorClusters) -> str:
    order = np.argsort(-clusters.fraction)[:6]
    return ", ".join(f"#{int(r):02x}{int(g):02x}{int(b):02x} {100 * clusters.fraction[j]:.0f}%"
                     for j in order for r, g, b in [np.round(clusters.centers_rgb[j])])


def load_chart(path, meters_per_pixel=None, *, n_clusters=None, water_color=None,
               water_pixel=None, seed: int = 0) -> LoadedChart:
    """Read a chart image and its georeference and build the occupancy grid.

    Args:
        path: PNG, JPEG or TIFF chart image; a world file beside it (.pgw, .jgw, .tfw,
            .wld, ...) or GeoTIFF tags give its latitude/longitude.
        meters_per_pixel: cell size (m). None: the georeference's ground pixel size if it
            gives one, else DEFAULT_METERS_PER_PIXEL. A value that disagrees with a
            georeference (by more than 1%) is an error.
        n_clusters: k-means clusters (2..32); None chooses them (see :func:`cluster_colors`).
        water_color: RGB ("#rrggbb", "r,g,b" or three numbers) of the water, instead of the
            blue-dominant rule.
        water_pixel: (row, col) of a pixel known to be water, instead of the rule.
        seed: seeds the pixel sample and k-means (same input and seed: identical grid).

    Raises:
        ChartError: bad file, scale, georeference or options; no water or no land found.
    """
    from maps.georef import SQUARE_TOLERANCE

    res = _check_scale(meters_per_pixel)
    path = os.fspath(path)
    rgb = read_image(path)
    H, W = rgb.shape[:2]
    geo = read_chart_georeference(path, (H, W))
    if res is None:
        res, scale_source = ((geo.meters_per_pixel, "georeference") if geo is not None
                             else (DEFAULT_METERS_PER_PIXEL, "default"))
    else:
        scale_source = "given"
        if geo is not None and abs(res - geo.meters_per_pixel) > SQUARE_TOLERANCE * res:
            raise ChartError(f"meters_per_pixel {res:g} disagrees with the georeference "
                             f"{geo.source} ({geo.meters_per_pixel:.4g} m per pixel)")
    rng = np.random.default_rng(seed)
    cls = classify_chart(rgb, n_clusters=n_clusters, water_color=water_color,
                         water_pixel=water_pixel, rng=rng)
    if not cls.free.any():
        if cls.two_level:
            why = "the image is black (forbidden) everywhere"
        elif cls.clusters is not None and not cls.water_clusters.any():
            why = (f"no colour cluster is water ({_describe_colors(cls.clusters)}); "
                   f"give the water colour or a water pixel")
        else:
            why = "every water region is narrower than 3 px"
        raise ChartError(f"chart image {path}: no water found: {why}")
    if cls.free.all():
        if cls.two_level:
            why = "the image is white (allowed) everywhere"
        elif cls.clusters is not None and cls.clusters.n_clusters == 1:
            why = "the image is a single colour"
        else:
            why = "no pixel reads as land, only water and ink (text, lines)"
        raise ChartError(f"chart image {path}: no land found ({why}); a chart must show "
                         f"a coastline")
    frame = None if geo is None or geo.georef is None else geo.georef.with_meters_per_pixel(res)
    grid = OccupancyGrid(free=cls.free, meters_per_pixel=res, georef=frame)
    return LoadedChart(grid=grid, path=path, classification=cls, georeference=geo,
                       scale_source=scale_source, seed=int(seed))


def load_grid(path, meters_per_pixel=None, *, n_clusters=None, water_color=None,
              water_pixel=None, seed: int = 0) -> OccupancyGrid:
    """The occupancy grid of a chart image (see :func:`load_chart` for the arguments)."""
    return load_chart(path, meters_per_pixel, n_clusters=n_clusters, water_color=water_color,
                      water_pixel=water_pixel, seed=seed).grid


# --- comparison with a truth mask -------------------------------------------------------
@dataclass(frozen=True)
class MaskComparison:
    """A free mask against a truth mask (both True = water).

    Attributes:
        iou: water intersection over union.
        n_truth_bodies, n_bodies: 4-connected water bodies in the truth and in the mask.
        lost: truth bodies with no water of the mask at all (closed off).
        split: truth bodies whose water falls into two or more bodies of the mask.
        merged: bodies of the mask holding water of two or more truth bodies.
        phantom: bodies of the mask on truth land only.
        max_boundary_shift_px: largest distance from a wrongly classified pixel to the
            truth's land/water boundary (0 when the masks agree).
        n_truth_land_bodies: 8-connected land bodies (islands, the mainland) of the truth.
        land_bodies_erased: truth land bodies with no land of the mask at all.
        land_px_lost: truth land pixels the mask calls water.
        inland_px_lost: of those, the pixels 2 px or more from the truth's water (distance
            between pixel centres; the image edge is not water).
        land_specks, land_speck_px: land components (8-connected) of the mask on truth
            water only (ink kept as land, a bright patch read as land), and their pixels.
        max_shore_shift_px: max_boundary_shift_px without the land specks: how far the
            shore itself moved.
    """

    iou: float
    n_truth_bodies: int
    n_bodies: int
    lost: int
    split: int
    merged: int
    phantom: int
    max_boundary_shift_px: float
    n_truth_land_bodies: int = 0
    land_bodies_erased: int = 0
    land_px_lost: int = 0
    inland_px_lost: int = 0
    land_specks: int = 0
    land_speck_px: int = 0
    max_shore_shift_px: float = 0.0

    @property
    def land_kept(self) -> bool:
        """No truth land body erased and no land pixel 2 px or more from water lost."""
        return self.land_bodies_erased == 0 and self.inland_px_lost == 0

    @property
    def connectivity_preserved(self) -> bool:
        """Every truth water body maps to exactly one body of the mask and back."""
        return self.lost == 0 and self.split == 0 and self.merged == 0 and self.phantom == 0


def compare_masks(truth, free) -> MaskComparison:
    """IoU, water-body correspondence and land kept of `free` against `truth` ((H, W) bool
    each, True = water)."""
    from scipy import ndimage

    truth = np.asarray(truth, dtype=bool)
    free = np.asarray(free, dtype=bool)
    if truth.shape != free.shape:
        raise ValueError(f"truth shape {truth.shape} != mask shape {free.shape}")
    union = int((truth | free).sum())
    iou = float((truth & free).sum() / union) if union else 1.0
    nt, lt = cv2.connectedComponents(truth.astype(np.uint8), connectivity=4)
    nf, lf = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
    both = truth & free
    pairs = np.unique(lt[both].astype(np.int64) * nf + lf[both])
    ti, fj = pairs // nf, pairs % nf
    per_truth = np.bincount(ti, minlength=nt)[1:]
    per_free = np.bincount(fj, minlength=nf)[1:]
    # land: every truth land body keeps land, every pixel 2+ px inland stays land
    land, our_land = ~truth, ~free
    nl, ll = cv2.connectedComponents(land.astype(np.uint8), connectivity=8)
    kept = np.zeros(nl, dtype=bool)
    kept[ll[land & our_land]] = True
    lost_land = land & free
    inland = ndimage.distance_transform_edt(land) >= 2.0 if lost_land.any() else land
    ns, ls = cv2.connectedComponents(our_land.astype(np.uint8), connectivity=8)
    on_land = np.zeros(ns, dtype=bool)
    on_land[ls[our_land & land]] = True
    speck = np.flatnonzero(~on_land[1:]) + 1
    in_speck = np.isin(ls, speck) if speck.size else np.zeros_like(land)
    wrong = truth != free
    shift, shore_shift = 0.0, 0.0
    if wrong.any():
        edge = truth ^ ndimage.binary_erosion(truth, border_value=1)  # truth water rim
        edge |= (~truth) ^ ndimage.binary_erosion(~truth, border_value=1)  # truth land rim
        if edge.any():
            dist = ndimage.distance_transform_edt(~edge)
            shift = float(dist[wrong].max())
            shore = wrong & ~in_speck
            shore_shift = float(dist[shore].max()) if shore.any() else 0.0
        else:
            shift = shore_shift = float("inf")
    return MaskComparison(iou=iou, n_truth_bodies=nt - 1, n_bodies=nf - 1,
                          lost=int((per_truth == 0).sum()), split=int((per_truth > 1).sum()),
                          merged=int((per_free > 1).sum()), phantom=int((per_free == 0).sum()),
                          max_boundary_shift_px=shift, n_truth_land_bodies=nl - 1,
                          land_bodies_erased=int((~kept[1:]).sum()),
                          land_px_lost=int(lost_land.sum()),
                          inland_px_lost=int((lost_land & inland).sum()),
                          land_specks=int(speck.size), land_speck_px=int(in_speck.sum()),
                          max_shore_shift_px=shore_shift)

"""The chart frame's georeference through pyproj (maps/georef.py): CRSs from .prj files and
GeoTIFF GeoKeys, datum shifts, ground scale, round trips against pyproj as the oracle, and
world files written for output rasters."""

from __future__ import annotations

import os
import pickle
import shutil
import warnings

import cv2
import numpy as np
import pytest
from pyproj import CRS, Geod, Proj, Transformer

from maps.chart import load_chart, load_grid
from maps.errors import ChartError
from maps.georef import (ChartFrame, Georef, PixelAffine, format_world_file,
                         georeference_from_affine, read_chart_georeference, world_file_outputs,
                         world_file_suffix, write_world_file)
from georef_charts import BUNDLED, bundled_rgb, utm_sw_corner, write_geotiff, write_utm_chart

GEOD = Geod(ellps="WGS84")
MM = 1e-3


def _oracle_xy(lonlat, epsg, affine, shape, res):
    """NED (x, y) of WGS-84 (lon, lat) on a chart: pyproj to the chart's CRS, then the
    affine inverted by a linear solve, then the pixel -> NED rule of the project's frame."""
    H, _ = shape
    X, Y = Transformer.from_crs(4326, epsg, always_xy=True).transform(lonlat[:, 0], lonlat[:, 1])
    M = np.array([[affine.a, affine.b], [affine.d, affine.e]])
    col, row = np.linalg.solve(M, np.stack([X - affine.c, Y - affine.f])).reshape(2, -1)
    return np.stack([(H - row - 0.5) * res, (col + 0.5) * res], axis=-1)


def _random_lonlat(frame, n=400, seed=1):
    """n WGS-84 points spread over (and a little beyond) the chart."""
    rng = np.random.default_rng(seed)
    xm, ym = frame.shape[0] * frame.meters_per_pixel, frame.shape[1] * frame.meters_per_pixel
    xy = rng.uniform([-0.1 * xm, -0.1 * ym], [1.1 * xm, 1.1 * ym], size=(n, 2))
    ll = frame.xy_to_latlon(xy)
    return ll[:, ::-1].copy()


def _geodesic_m(lonlat_a, lonlat_b):
    return GEOD.inv(lonlat_a[:, 0], lonlat_a[:, 1], lonlat_b[:, 0], lonlat_b[:, 1])[2]


# --- the two test charts: WGS-84 world file and UTM GeoTIFF --------------------------------
def test_wgs84_world_file_round_trip_with_pyproj_as_oracle():
    grid = load_grid(BUNDLED)
    geo = read_chart_georeference(BUNDLED, grid.shape)
    assert geo.crs_name == "WGS 84" and geo.crs_source.startswith("assumed WGS 84")
    lonlat = _random_lonlat(grid.georef)
    xy = grid.latlon_to_xy(lonlat[:, ::-1])
    oracle = _oracle_xy(lonlat, 4326, geo.affine, grid.shape, grid.meters_per_pixel)
    assert np.abs(xy - oracle).max() < MM
    back = grid.xy_to_latlon(xy)[:, ::-1]
    assert _geodesic_m(lonlat, back).max() < MM
    # every pixel centre is where the world file puts it
    H, W = grid.shape
    rc = np.stack(np.meshgrid(np.arange(H), np.arange(W), indexing="ij"), -1).reshape(-1, 2)
    ll = grid.xy_to_latlon(grid.rc_to_xy(rc))[:, ::-1]
    assert _geodesic_m(ll, geo.affine.apply(rc[:, 1], rc[:, 0])).max() < MM


def test_utm_geotiff_round_trip_with_pyproj_as_oracle(tmp_path):
    tif = write_utm_chart(tmp_path)
    loaded = load_chart(tif)
    grid, geo = loaded.grid, loaded.georeference
    assert geo.crs_name == "WGS 84 / UTM zone 21N"
    assert geo.crs_source == "GeoTIFF ProjectedCSTypeGeoKey 32621"
    assert np.array_equal(grid.free, load_grid(BUNDLED).free)  # same pixels
    lonlat = _random_lonlat(grid.georef, seed=2)
    xy = grid.latlon_to_xy(lonlat[:, ::-1])
    oracle = _oracle_xy(lonlat, 32621, geo.affine, grid.shape, grid.meters_per_pixel)
    assert np.abs(xy - oracle).max() < MM
    assert _geodesic_m(lonlat, grid.xy_to_latlon(xy)[:, ::-1]).max() < MM
    # the SW corner is the tiepoint's corner: (E0, N0) in UTM
    e0, n0 = utm_sw_corner()
    lon0, lat0 = Transformer.from_crs(32621, 4326, always_xy=True).transform(e0, n0)
    assert _geodesic_m(np.array([[lon0, lat0]]),
                       np.array([[grid.georef.lon0_deg, grid.georef.lat0_deg]]))[0] < MM


def test_projected_chart_scale_is_ground_metres_at_the_centre(tmp_path):
    """UTM metres are not ground metres (k = 0.9997 here): the frame's are, at the centre."""
    grid = load_grid(write_utm_chart(tmp_path))
    H, W = grid.shape
    lat_c, lon_c = grid.xy_to_latlon(np.array(grid.extent_m) / 2)
    k = Proj(CRS.from_epsg(32621)).get_factors(lon_c, lat_c).meridional_scale
    assert grid.meters_per_pixel == pytest.approx(10.0 / k, rel=1e-6)
    # distances in the frame are geodesic distances on the ground to 1e-5 here
    rng = np.random.default_rng(3)
    a, b = rng.uniform(0, 2500, (200, 2)), rng.uniform(0, 2500, (200, 2))
    frame_d = np.hypot(*(a - b).T)
    ground = _geodesic_m(grid.xy_to_latlon(a)[:, ::-1], grid.xy_to_latlon(b)[:, ::-1])
    assert np.abs(frame_d / ground - 1).max() < 1e-5


def test_frame_axes_and_meridian_convergence(tmp_path):
    """Up the chart is true north on a lon/lat chart and grid north on a UTM one, rotated
    by the meridian convergence that PROJ reports."""
    a = read_chart_georeference(BUNDLED, (250, 250)).affine
    north_up = georeference_from_affine(PixelAffine(a.a, 0.0, a.c, 0.0, a.e, a.f), (250, 250))
    centre = np.array([1250.0, 1250.0])
    assert abs(north_up.georef.convergence_deg(centre)) < 1e-6
    # the bundled world file (fitted to a chart drawn on a tangent plane) leans 0.013 deg
    g_ll = load_grid(BUNDLED)
    assert abs(g_ll.georef.convergence_deg(centre)) < 0.02
    g_utm = load_grid(write_utm_chart(tmp_path))
    lat, lon = g_utm.xy_to_latlon(centre)
    conv = Proj(CRS.from_epsg(32621)).get_factors(lon, lat).meridian_convergence
    assert g_utm.georef.convergence_deg(centre) == pytest.approx(conv, abs=1e-5)
    assert -0.9 < conv < -0.8  # 58.1 W is 1.1 deg west of zone 21's central meridian


def test_utm_world_file_with_prj_equals_the_geotiff(tmp_path):
    tif_grid = load_grid(write_utm_chart(tmp_path))
    png = tmp_path / "utm.png"
    cv2.imwrite(str(png), cv2.imread(BUNDLED))
    e0, n0 = utm_sw_corner()
    H = tif_grid.shape[0]
    (tmp_path / "utm.pgw").write_text(format_world_file(
        PixelAffine(a=10.0, b=0.0, c=e0 + 5.0, d=0.0, e=-10.0, f=n0 + H * 10.0 - 5.0)))
    (tmp_path / "utm.prj").write_text(CRS.from_epsg(32621).to_wkt("WKT1_ESRI"))
    loaded = load_chart(png)
    assert loaded.georeference.crs_source == str(tmp_path / "utm.prj")
    assert loaded.grid.meters_per_pixel == pytest.approx(tif_grid.meters_per_pixel, rel=1e-12)
    xy = np.array([[0.0, 0.0], [1234.5, 678.9], [2500.0, 2500.0]])
    assert np.abs(loaded.grid.xy_to_latlon(xy) - tif_grid.xy_to_latlon(xy)).max() < 1e-11


def test_wgs84_prj_beside_the_world_file_changes_nothing(tmp_path):
    for ext in (".png", ".pgw"):
        shutil.copy(BUNDLED.replace(".png", ext), tmp_path / f"c{ext}")
    plain = load_chart(tmp_path / "c.png")
    (tmp_path / "c.prj").write_text(CRS.from_epsg(4326).to_wkt("WKT1_ESRI"))
    with_prj = load_chart(tmp_path / "c.png")
    assert with_prj.georeference.crs_source == str(tmp_path / "c.prj")
    assert plain.grid.meters_per_pixel == with_prj.grid.meters_per_pixel
    xy = np.array([[10.0, 20.0], [2400.0, 100.0]])
    assert np.array_equal(plain.grid.xy_to_latlon(xy), with_prj.grid.xy_to_latlon(xy))


# --- datums, other projections, units ------------------------------------------------------
def test_nad27_chart_gets_its_datum_shift(tmp_path):
    """Same numbers, NAD27 instead of WGS 84: ~200 m apart in Newfoundland; the shift is the
    one PROJ itself applies, and its accuracy is reported."""
    rgb = bundled_rgb()
    e0, n0 = utm_sw_corner()
    H = rgb.shape[0]
    wgs = load_chart(write_geotiff(tmp_path / "wgs.tif", rgb, pixel_m=10, west=e0,
                                   north=n0 + 10 * H, epsg=32621))
    nad = load_chart(write_geotiff(tmp_path / "nad.tif", rgb, pixel_m=10, west=e0,
                                   north=n0 + 10 * H, epsg=26721))
    assert nad.georeference.datum == "North American Datum 1927"
    assert "NAD27 to WGS 84" in nad.georeference.transformation
    assert nad.georeference.transformation_accuracy_m > 0
    xy = np.array([[1250.0, 1250.0]])
    a, b = wgs.grid.xy_to_latlon(xy)[:, ::-1], nad.grid.xy_to_latlon(xy)[:, ::-1]
    assert 100 < _geodesic_m(a, b)[0] < 400
    XY = nad.grid.georef.xy_to_map(xy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "best transformation is not available" (a grid)
        lon, lat = Transformer.from_crs(26721, 4326, always_xy=True).transform(XY[:, 0], XY[:, 1])
    assert _geodesic_m(b, np.stack([lon, lat], -1))[0] < MM


def test_web_mercator_chart_is_scaled_to_the_ground(tmp_path):
    """EPSG:3857 metres are 1/cos(lat) ground metres: a '10 m' pixel at 49 N is 6.56 m."""
    x0, y0 = Transformer.from_crs(4326, 3857, always_xy=True).transform(-58.1441, 49.0283)
    png = tmp_path / "wm.png"
    cv2.imwrite(str(png), cv2.imread(BUNDLED))
    (tmp_path / "wm.pgw").write_text(format_world_file(
        PixelAffine(a=10.0, b=0.0, c=x0 + 5, d=0.0, e=-10.0, f=y0 + 2500 - 5)))
    (tmp_path / "wm.prj").write_text(CRS.from_epsg(3857).to_wkt("WKT1_ESRI"))
    grid = load_grid(png)
    lat_c, _ = grid.xy_to_latlon(np.array(grid.extent_m) / 2)
    assert grid.meters_per_pixel == pytest.approx(10 * np.cos(np.radians(lat_c)), rel=4e-3)
    a, b = np.array([[0.0, 0.0]]), np.array([[0.0, grid.extent_m[1]]])
    ground = _geodesic_m(grid.xy_to_latlon(a)[:, ::-1], grid.xy_to_latlon(b)[:, ::-1])[0]
    assert ground == pytest.approx(grid.extent_m[1], rel=5e-3)


def test_state_plane_feet_chart(tmp_path):
    """A projected CRS in US survey feet (NY Long Island, EPSG:2263): 30 ft pixels are
    9.14 m on the ground."""
    x0, y0 = Transformer.from_crs(4326, 2263, always_xy=True).transform(-73.0, 40.8)
    png = tmp_path / "ft.png"
    cv2.imwrite(str(png), cv2.imread(BUNDLED))
    (tmp_path / "ft.pgw").write_text(format_world_file(
        PixelAffine(a=30.0, b=0.0, c=x0 + 15, d=0.0, e=-30.0, f=y0 + 7500 - 15)))
    (tmp_path / "ft.prj").write_text(CRS.from_epsg(2263).to_wkt("WKT1_ESRI"))
    grid = load_grid(png)
    assert grid.meters_per_pixel == pytest.approx(30 * 1200 / 3937, rel=1e-3)
    lat, lon = grid.georef.lat0_deg, grid.georef.lon0_deg
    assert abs(lat - 40.8) < 1e-6 and abs(lon + 73.0) < 1e-6


def test_geographic_geotiff_key_with_another_datum(tmp_path):
    """GeographicTypeGeoKey 4267 (NAD27 lon/lat): the datum shift is applied."""
    geo = read_chart_georeference(BUNDLED, (250, 250))
    path = tmp_path / "nad27.tif"
    _write_geotiff_affine(path, bundled_rgb(), geo.affine, 4267)
    nad = load_chart(path)
    assert nad.georeference.crs_source == "GeoTIFF GeographicTypeGeoKey 4267"
    assert nad.georeference.geographic and "NAD27" in nad.georeference.transformation
    xy = np.array([[1250.0, 1250.0]])
    got = nad.grid.xy_to_latlon(xy)[:, ::-1]
    assert 30 < _geodesic_m(got, load_grid(BUNDLED).xy_to_latlon(xy)[:, ::-1])[0] < 400
    X, Y = nad.grid.georef.xy_to_map(xy).T
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lon, lat = Transformer.from_crs(4267, 4326, always_xy=True).transform(X, Y)
    assert _geodesic_m(got, np.stack([lon, lat], -1))[0] < MM


def _write_geotiff_affine(path, rgb, a: PixelAffine, epsg):
    from PIL import Image, TiffImagePlugin

    ifd = TiffImagePlugin.ImageFileDirectory_v2()
    ifd[33550] = (a.a, -a.e, 0.0)
    ifd.tagtype[33550] = 12
    ifd[33922] = (0.0, 0.0, 0.0, a.c - 0.5 * a.a, a.f - 0.5 * a.e, 0.0)
    ifd.tagtype[33922] = 12
    ifd[34735] = (1, 1, 0, 3, 1024, 0, 1, 2, 1025, 0, 1, 1, 2048, 0, 1, epsg)
    ifd.tagtype[34735] = 3
    Image.fromarray(rgb).save(str(path), tiffinfo=ifd)


# --- bad georeferences ---------------------------------------------------------------------
def _chart_with_world_file(tmp_path, affine, prj=None):
    png = tmp_path / "bad.png"
    cv2.imwrite(str(png), cv2.imread(BUNDLED))
    (tmp_path / "bad.pgw").write_text(format_world_file(affine))
    if prj is not None:
        (tmp_path / "bad.prj").write_text(prj)
    return png


def test_latitude_out_of_range_is_a_clear_error(tmp_path):
    png = _chart_with_world_file(tmp_path, PixelAffine(a=1.4e-4, b=0, c=-58.1, d=0, e=-9e-5,
                                                       f=95.0))
    with pytest.raises(ChartError, match=r"latitude 95 is out of range.*bad.pgw|bad.pgw.*latitude 95"):
        load_grid(png)
    png = _chart_with_world_file(tmp_path, PixelAffine(a=1.4e-4, b=0, c=-58.1, d=0, e=-9e-5,
                                                       f=95.0), prj=CRS.from_epsg(4326).to_wkt())
    with pytest.raises(ChartError, match="latitude 95 is out of range"):
        load_grid(png)


def test_unusable_crs_files_are_clear_errors(tmp_path):
    aff = PixelAffine(a=10.0, b=0, c=500000.0, d=0, e=-10.0, f=5400000.0)
    with pytest.raises(ChartError, match=r"bad.prj: not a coordinate system"):
        load_grid(_chart_with_world_file(tmp_path, aff, prj="PROJCS[nonsense"))
    with pytest.raises(ChartError, match="neither geographic nor projected"):
        load_grid(_chart_with_world_file(tmp_path, aff, prj=CRS.from_epsg(4978).to_wkt()))
    with pytest.raises(ChartError, match="bad.prj: it is empty"):
        load_grid(_chart_with_world_file(tmp_path, aff, prj="  \n"))


def test_projected_numbers_without_a_crs_give_the_scale_only(tmp_path):
    """No .prj, no GeoKeys: metres of an unknown CRS are never guessed into lat/lon."""
    png = _chart_with_world_file(tmp_path, PixelAffine(a=5.0, b=0, c=500000.0, d=0, e=-5.0,
                                                       f=5400000.0))
    loaded = load_chart(png)
    assert loaded.grid.georef is None and loaded.georeference.crs_name is None
    assert loaded.grid.meters_per_pixel == 5.0


def test_unknown_projected_geotiff_in_feet_is_scaled(tmp_path):
    """A user-defined projected CRS with ProjLinearUnitsGeoKey = US survey foot."""
    path = write_geotiff(tmp_path / "ft.tif", bundled_rgb(), pixel_m=30.0, west=1e6,
                         north=2e6, epsg=None, model=1, extra_keys=[(3076, 0, 1, 9003)])
    loaded = load_chart(path)
    assert loaded.grid.georef is None
    assert loaded.grid.meters_per_pixel == pytest.approx(30 * 1200 / 3937)


# --- the frame object ----------------------------------------------------------------------
def test_a_given_scale_keeps_pixels_where_the_chart_puts_them():
    """--meters-per-pixel 10.05 (within 1 % of the georeference): the frame follows the
    grid's cells, so a cell's lat/lon is still its pixel's."""
    grid = load_grid(BUNDLED, meters_per_pixel=10.05)
    geo = read_chart_georeference(BUNDLED, grid.shape)
    assert grid.georef.meters_per_pixel == 10.05
    rc = np.array([[0, 0], [249, 249], [100, 37]])
    ll = grid.xy_to_latlon(grid.rc_to_xy(rc))[:, ::-1]
    assert _geodesic_m(ll, geo.affine.apply(rc[:, 1], rc[:, 0])).max() < MM


def test_chart_frame_pickles(tmp_path):
    """Campaign workers receive the world by pickle: the frame travels as strings."""
    grid = load_grid(write_utm_chart(tmp_path))
    xy = np.array([[100.0, 2000.0]])
    expect = grid.xy_to_latlon(xy)
    g2 = pickle.loads(pickle.dumps(grid))
    assert isinstance(g2.georef, ChartFrame)
    assert np.array_equal(g2.xy_to_latlon(xy), expect)


def test_tangent_plane_georef_matches_pyproj_topocentric():
    """Georef (the ENU tangent plane, used by the ROS export) against PROJ's topocentric
    conversion as the oracle."""
    geo = Georef(49.0283, -58.1441)
    rng = np.random.default_rng(4)
    ll = geo.xy_to_latlon(rng.uniform(-12_000, 12_000, (300, 2)))
    pipe = Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step +proj=cart "
        "+ellps=WGS84 +step +proj=topocentric +ellps=WGS84 +lat_0=49.0283 +lon_0=-58.1441 +h_0=0")
    e, n, _ = pipe.transform(ll[:, 1], ll[:, 0], np.zeros(len(ll)))
    assert np.abs(geo.latlon_to_xy(ll) - np.stack([n, e], -1)).max() < MM


# --- world files for output rasters --------------------------------------------------------
@pytest.mark.parametrize("which", ["wgs84", "utm"])
def test_world_file_for_an_output_raster_reads_back(tmp_path, which):
    src = BUNDLED if which == "wgs84" else write_utm_chart(tmp_path)
    loaded = load_chart(src)
    out = tmp_path / "out"
    out.mkdir()
    occ = out / "occupancy.png"
    cv2.imwrite(str(occ), np.where(loaded.grid.free, 255, 0).astype(np.uint8))
    written = write_world_file(loaded.georeference, occ)
    assert sorted(os.path.basename(p) for p in written) == ["occupancy.pgw", "occupancy.prj"]
    back = read_chart_georeference(occ, loaded.grid.shape)
    assert back.crs_source == str(out / "occupancy.prj")
    assert CRS.from_wkt(back.crs_wkt).equals(CRS.from_wkt(loaded.georeference.crs_wkt),
                                             ignore_axis_order=True)
    xy = np.random.default_rng(5).uniform(0, 2500, (50, 2))
    a = back.georef.with_meters_per_pixel(loaded.grid.meters_per_pixel).xy_to_latlon(xy)
    assert _geodesic_m(a[:, ::-1], loaded.grid.xy_to_latlon(xy)[:, ::-1]).max() < MM


def test_world_file_outputs_names_and_edge_cases(tmp_path):
    assert world_file_suffix("occupancy.png") == ".pgw"
    assert world_file_suffix("a.jpg") == ".jgw" and world_file_suffix("b.tif") == ".tfw"
    assert world_file_outputs(None, "occupancy.png") == {}
    geo = read_chart_georeference(BUNDLED, (250, 250))
    with pytest.raises(ValueError, match="shape"):
        world_file_outputs(geo, "occupancy.png", shape=(10, 10))
    # a chart of unknown CRS: the world file, no .prj
    png = _chart_with_world_file(tmp_path, PixelAffine(a=5.0, b=0, c=5e5, d=0, e=-5.0, f=5.4e6))
    files = world_file_outputs(load_chart(png).georeference, "occupancy.png")
    assert list(files) == ["occupancy.pgw"]


# --- the documented difference to the old tangent-plane frame (docs/model.md, Frame) -------
def _old_tangent_plane_latlon(affine, shape):
    """Lat/lon of every pixel centre as the frame had them before: the ENU tangent plane at
    the SW corner, pixels of the size measured along the south and west edges."""
    H, W = shape
    lon0, lat0 = affine.apply(-0.5, H - 0.5)
    old = Georef(float(lat0), float(lon0))
    ll = affine.apply([W - 0.5, -0.5], [H - 0.5, -0.5])
    xy = old.latlon_to_xy(ll[:, ::-1])
    res = 0.5 * (np.hypot(*xy[0]) / W + np.hypot(*xy[1]) / H)
    rows, cols = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    xy = np.stack([(H - rows - 0.5) * res, (cols + 0.5) * res], -1)
    return old.xy_to_latlon(xy).reshape(-1, 2), rows.ravel(), cols.ravel(), res


def test_old_tangent_plane_frame_was_within_063_m_on_the_bundled_chart():
    geo = read_chart_georeference(BUNDLED, (250, 250))
    ll_old, rows, cols, res_old = _old_tangent_plane_latlon(geo.affine, (250, 250))
    ll_chart = geo.affine.apply(cols, rows)[:, ::-1]
    d = _geodesic_m(ll_old[:, ::-1], ll_chart[:, ::-1])
    print(f"\nbundled chart: old frame vs the world file at pixel centres: max {d.max():.3f} m, "
          f"median {np.median(d):.3f} m; pixel {res_old:.6f} m -> "
          f"{geo.meters_per_pixel:.7f} m")
    assert 0.5 < d.max() < 0.63
    assert geo.meters_per_pixel == pytest.approx(10.0, abs=1e-5)  # the size it was drawn at


def test_old_tangent_plane_frame_drifts_tens_of_metres_on_a_25_km_chart():
    """A north-up lon/lat chart of 2500 x 2500 px at 10 m (what the real-mission-size issue
    needs): the SW tangent plane puts pixel centres tens of metres from where the chart
    does; the frame through the affine puts them on the chart's positions."""
    a = read_chart_georeference(BUNDLED, (250, 250)).affine
    big = PixelAffine(a=a.a, b=0.0, c=a.c, d=0.0, e=a.e, f=a.f + 2250 * -a.e)
    shape = (2500, 2500)
    ll_old, rows, cols, _ = _old_tangent_plane_latlon(big, shape)
    sub = slice(None, None, 997)
    ll_chart = big.apply(cols[sub], rows[sub])[:, ::-1]
    d = _geodesic_m(ll_old[sub][:, ::-1], ll_chart[:, ::-1])
    frame = georeference_from_affine(big, shape).georef
    xy = np.stack([(2500 - rows[sub] - 0.5), (cols[sub] + 0.5)], -1) * frame.meters_per_pixel
    d_new = _geodesic_m(frame.xy_to_latlon(xy)[:, ::-1], ll_chart[:, ::-1])
    print(f"\n25 km lon/lat chart: old frame vs the chart at pixel centres: max "
          f"{d.max():.1f} m; new frame: max {d_new.max() * 1000:.2g} mm")
    assert d.max() > 40 and d_new.max() < MM

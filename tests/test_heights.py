"""Heights on the globe (output/heights.py): a survey's gravity-related heights moved to the
ellipsoid by PROJ's best grid here, the choice recorded, and a warning that says how far off
the heights may be wherever they cannot be moved or their datum is unsaid."""

import numpy as np
import pytest

from mpirecon.errors import InputError
from mpirecon.output import heights
from mpirecon.output.heights import EGM96, height_model
from mpirecon.store.crs import given_vertical_datum, horizontal_of, vertical_datum_of

MIDDLE = (770500.0, 6277500.0, 60.0)  # the Montpellier block, Lambert-93, IGN69 heights


def egm96_undulation(lon, lat) -> float:
    """EGM96's N, computed here apart from the module: PROJ's vgridshift on its grid."""
    from pyproj import Transformer

    heights._find_system_grids()
    shift = Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
        f"+step +proj=vgridshift +grids={EGM96} +multiplier=1 "
        "+step +proj=unitconvert +xy_in=rad +xy_out=deg")
    return float(shift.transform(lon, lat, 0.0)[2])


def lon_lat(x, y):
    from pyproj import Transformer

    return Transformer.from_crs("EPSG:2154", "EPSG:4326", always_xy=True).transform(x, y)


def test_a_datum_without_its_grid_takes_egm96_and_says_which_grid_is_missing():
    model, to_geodetic = height_model("EPSG:2154", "EPSG:5720", MIDDLE)
    assert (model.method, model.grid) == ("egm96", EGM96)
    assert "fr_ign_RAF20.tif" in model.warning and "EGM96" in model.warning
    lon, lat = lon_lat(*MIDDLE[:2])
    n = egm96_undulation(lon, lat)
    assert 45 < n < 55  # the geoid is about 50 m above the ellipsoid in the south of France
    x = np.array([MIDDLE[0], MIDDLE[0] + 500.0])
    y = np.array([MIDDLE[1], MIDDLE[1] - 500.0])
    z = np.array([60.0, 12.5])
    lons, lats, h = to_geodetic.transform(x, y, z)
    expected = z + [egm96_undulation(a, b) for a, b in zip(lons, lats)]
    assert np.allclose(h, expected, atol=1e-6)
    assert model.record()["undulation_at_middle_m"] == pytest.approx(n, abs=1e-3)


def test_a_datum_whose_grid_is_installed_is_moved_by_projs_own_transformation():
    """EGM96 height (EPSG:5773) has PROJ's own transformation, by egm96_15.gtx: the national
    path, taken where a datum's grid is there."""
    model, to_geodetic = height_model("EPSG:2154", "EPSG:5773", MIDDLE)
    # PROJ names the grid by its GeoTIFF name; proj-data's egm96_15.gtx stands for it
    assert (model.method, model.grid, model.warning) == ("national", "us_nga_egm96_15.tif", None)
    lon, lat, h = to_geodetic.transform(*MIDDLE)
    assert h == pytest.approx(MIDDLE[2] + egm96_undulation(lon, lat), abs=0.01)


def test_unsaid_heights_are_left_as_they_are_with_the_offset_they_may_have():
    model, to_geodetic = height_model("EPSG:2154", "", MIDDLE)
    assert model.method == "none" and model.grid is None
    n = egm96_undulation(*lon_lat(*MIDDLE[:2]))
    assert f"too low by {n:.1f} m here" in model.warning and "--vertical-datum" in model.warning
    assert to_geodetic.transform(*MIDDLE)[2] == pytest.approx(MIDDLE[2])
    ellipsoidal, _ = height_model("EPSG:2154", "ellipsoidal", MIDDLE)
    assert ellipsoidal.warning is None and ellipsoidal.record()["vertical_datum"] == "ellipsoidal"


def test_without_any_geoid_grid_the_warning_gives_the_geoids_range(monkeypatch):
    monkeypatch.setattr(heights, "_egm96", lambda: None)
    model, to_geodetic = height_model("EPSG:2154", "EPSG:5720", MIDDLE)
    assert model.method == "none" and "-106 to +85 m" in model.warning
    assert to_geodetic.transform(*MIDDLE)[2] == pytest.approx(MIDDLE[2])
    unsaid, _ = height_model("EPSG:2154", "", MIDDLE)
    assert "-106 to +85 m" in unsaid.warning


def test_the_vertical_datum_is_read_from_a_compound_system_and_checked_when_given():
    assert vertical_datum_of("EPSG:2154+5720") == "EPSG:5720"
    assert vertical_datum_of("EPSG:2154") == ""
    assert "Lambert-93" in horizontal_of("EPSG:2154+5720")
    assert given_vertical_datum("EPSG:5703") == "EPSG:5703"
    assert given_vertical_datum("Ellipsoidal") == "ellipsoidal"
    with pytest.raises(InputError, match="not a vertical coordinate system"):
        given_vertical_datum("EPSG:2154")


def test_ingest_keeps_the_datum_of_the_inputs_or_the_one_given(tmp_path):
    from mpirecon.store.format import read_meta
    from mpirecon.store.ingest import ingest

    np.save(tmp_path / "p.npy", np.random.default_rng(1).uniform(0, 50, (2000, 3)))
    compound = ingest([str(tmp_path / "p.npy")], str(tmp_path / "a.h5"), crs="EPSG:2154+5720")
    assert compound.vertical_datum == "EPSG:5720"
    assert read_meta(str(tmp_path / "a.h5")).vertical_datum == "EPSG:5720"
    ingest([str(tmp_path / "p.npy")], str(tmp_path / "b.h5"), crs="EPSG:2154",
           vertical_datum="EPSG:5720")
    assert read_meta(str(tmp_path / "b.h5")).vertical_datum == "EPSG:5720"
    ingest([str(tmp_path / "p.npy")], str(tmp_path / "c.h5"), crs="EPSG:2154")
    assert read_meta(str(tmp_path / "c.h5")).vertical_datum == ""


def test_a_las_whose_wkt_is_compound_gives_its_vertical_datum_to_the_store(tmp_path):
    """A LAS 1.4 whose WKT VLR names a compound system (Lambert-93 + NGF-IGN69 height): the
    store keeps the vertical part as its heights' datum, with no flag given."""
    import laspy
    import pyproj

    from mpirecon.store.format import read_meta
    from mpirecon.store.ingest import ingest

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(
        pyproj.CRS("EPSG:2154+5720").to_wkt()))
    header.offsets, header.scales = [770000.0, 6277000.0, 0.0], [0.01, 0.01, 0.01]
    las = laspy.LasData(header)
    rng = np.random.default_rng(2)
    las.x, las.y = rng.uniform(770000, 770100, 500), rng.uniform(6277000, 6277100, 500)
    las.z = rng.uniform(20, 40, 500)
    las.write(str(tmp_path / "compound.las"))
    ingest([str(tmp_path / "compound.las")], str(tmp_path / "s.h5"))
    assert read_meta(str(tmp_path / "s.h5")).vertical_datum == "EPSG:5720"

"""Config loading: valid configs resolve, bad ones fail with the key path, what was expected and what was found."""

import copy

import pytest
import yaml

from pipeline.config import load_config, parse_config
from pipeline.errors import ConfigError

MINIMAL = {
    "cases": [
        {
            "name": "a",
            "camera": "C-120",
            "stations": [{"position_m": [11.4, 20, 2]}, {"position_m": [12.6, 20, 2]}],
        }
    ]
}


def _with(**changes):
    data = copy.deepcopy(MINIMAL)
    case = data["cases"][0]
    for key, value in changes.items():
        if key.startswith("case_"):
            case[key[5:]] = value
        else:
            data[key] = value
    return data


def test_minimal_config_gets_the_documented_defaults():
    cfg = parse_config(MINIMAL)
    assert cfg.image_sigma_um == 5.0
    assert cfg.simulation.trials == 10_000
    assert cfg.test_object.planes_y_m == (0.0, 2.0, 3.0)
    cam = cfg.camera("C-120")
    assert (cam.principal_distance_mm, cam.format_mm) == (64.0, (80.0, 60.0))
    assert cfg.camera("P-31").format_mm == (117.0, 90.0)
    assert len(cfg.test_object.x_m.values()) == 25 and len(cfg.test_object.z_m.values()) == 8
    sensor = cfg.render.sensor
    assert (sensor.white_e, sensor.full_well_e, sensor.read_noise_e, sensor.bits, sensor.blur_sigma_px) == (
        20000.0, 30000.0, 10.0, 12, 0.0)  # fmt: skip
    assert (cfg.render.spp, cfg.render.edge_spp, cfg.render.rim) == (4, 4096, "exact")


def test_custom_camera_from_a_preset_overrides_fields():
    cfg = parse_config(_with(cameras={"fine": {"preset": "P-31", "pixel_pitch_um": 4}}, case_camera="fine"))
    cam = cfg.camera("fine")
    assert (cam.principal_distance_mm, cam.pixel_pitch_um, cam.name) == (100.0, 4.0, "fine")
    resolved = cfg.resolved()
    assert resolved["cameras"]["fine"]["pixel_pitch_um"] == 4.0
    assert parse_config(resolved) == cfg  # the resolved config loads back to the same run


@pytest.mark.parametrize(
    ("data", "pattern"),
    [
        (_with(case_camera="C-12"), r"cases\[0\]\.camera: expected one of \['C-120', 'P-31'\].*found 'C-12'"),
        (
            _with(case_stations=[{"position_m": [0, 1, 2]}]),
            r"cases\[0\]\.stations: expected 2 stations \(a stereo pair\), or 2 to 50 with an `adjustment:`.*found 1",
        ),
        (_with(image_sigma_um=-1), r"image_sigma_um: Input should be greater than 0; found -1"),
        (_with(simulation={"trials": 1}), r"simulation\.trials: Input should be greater than or equal to 2; found 1"),
        (_with(simulaton={"trials": 10}), r"simulaton: unknown key .*fix: check its spelling"),
        (_with(case_coverage_mm=[80, 0]), r"cases\[0\]\.coverage_mm: expected a positive width and height"),
        ({"name": "x"}, r"cases: required key is missing"),
        (
            _with(case_stations=[{"position_m": [0, 1]}, {"position_m": [1, 1, 2]}]),
            r"cases\[0\]\.stations\[0\]\.position_m: too few values \(no item \[2\]\)",
        ),
        (_with(cameras={"x": {"preset": "RC-30"}}), r"expected preset one of \['C-120', 'P-31'\], found 'RC-30'"),
    ],
)
def test_bad_configs_fail_with_path_expected_and_found(data, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse_config(data, source="t.yaml")


def test_duplicate_case_names_and_count_mismatch():
    data = copy.deepcopy(MINIMAL)
    data["cases"].append(copy.deepcopy(data["cases"][0]))
    with pytest.raises(ConfigError, match=r"expected unique case names, found duplicates \['a'\]"):
        parse_config(data)
    bad = _with(case_published={"n_points": [1, 2]})
    with pytest.raises(ConfigError, match=r"published\.n_points: expected 3 counts \(one per plane\), found 2"):
        parse_config(bad)


@pytest.mark.parametrize("name", ["../../x", "/abs/path", "..", ".", ".hidden", "a/b", "a\\b", "a b", "", "x" * 65])
def test_a_case_name_that_is_not_one_folder_name_is_refused(name):
    """cases/<name> is the case's folder: a name that would leave it (or hide it) is refused at the boundary."""
    with pytest.raises(ConfigError, match=r"cases\[0\]\.name: expected a case name of 1-64 letters.*fix: rename"):
        parse_config(_with(case_name=name))


@pytest.mark.parametrize("name", ["7", 7, "phi15", "omega-kappa", "r0.5_b", "x" * 64])
def test_ordinary_case_names_are_accepted(name):
    assert parse_config(_with(case_name=name)).cases[0].name == str(name)


def test_infinite_and_nan_numbers_are_refused_everywhere():
    data = _with(image_sigma_um=float("inf"))
    data["cases"][0]["stations"][1]["position_m"][1] = float("nan")
    with pytest.raises(ConfigError) as err:
        parse_config(data)
    assert "image_sigma_um: expected a finite number, found inf; fix:" in str(err.value)
    assert "cases[0].stations[1].position_m[1]: expected a finite number, found nan; fix:" in str(err.value)


def test_file_level_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"expected a YAML config file, found nothing there"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("cases: [\n")
    with pytest.raises(ConfigError, match=r"not valid YAML"):
        load_config(bad)
    lst = tmp_path / "list.yaml"
    lst.write_text(yaml.safe_dump([1, 2]))
    with pytest.raises(ConfigError, match=r"expected a mapping at the top level .* found list"):
        load_config(lst)


def test_a_file_that_would_exhaust_the_reader_is_refused(tmp_path):
    """An alias bomb (nine levels of nine aliases: 9^9 strings once expanded, 300 bytes on disk) is refused while
    counting, a non-UTF-8 file names its first bad byte, and `base:` must name a YAML file within a short chain."""
    lines = ['l0: &l0 ["x","x","x","x","x","x","x","x","x"]']
    lines += [f"l{i}: &l{i} [{','.join([f'*l{i - 1}'] * 9)}]" for i in range(1, 9)]
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=r"expected at most 100000 values once aliases .* are expanded.*fix:"):
        load_config(bomb)
    many = tmp_path / "aliases.yaml"
    many.write_text("a: &a 1\nb: [" + ", ".join(["*a"] * 101) + "]\n")
    with pytest.raises(ConfigError, match=r"not valid YAML \(more than 100 alias references"):
        load_config(many)
    latin = tmp_path / "latin1.yaml"
    latin.write_bytes("name: Gruß\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"expected UTF-8 text, found byte 0xdf at offset 9; fix: save"):
        load_config(latin)
    not_yaml = tmp_path / "pw.yaml"
    not_yaml.write_text("base: /etc/passwd\n")
    with pytest.raises(ConfigError, match=r"base: expected the path of another config file \(.yaml or .yml\)"):
        load_config(not_yaml)
    for i in range(10):  # c0 <- c1 <- ... <- c9: nine links
        text = yaml.safe_dump(MINIMAL) if i == 0 else f"base: c{i - 1}.yaml\n"
        (tmp_path / f"c{i}.yaml").write_text(text)
    assert load_config(tmp_path / "c7.yaml").cases[0].name == "a"
    with pytest.raises(ConfigError, match=r"expected at most 8 configs in a `base:` chain"):
        load_config(tmp_path / "c9.yaml")
    big = tmp_path / "big.yaml"
    big.write_text("# " + "x" * (1 << 20) + "\n")
    with pytest.raises(ConfigError, match=r"expected a config file of at most 1048576 bytes"):
        load_config(big)


def test_sizes_that_would_hang_a_run_are_refused():
    with pytest.raises(ConfigError, match=r"simulation\.trials: Input should be less than or equal to 10000000"):
        parse_config(_with(simulation={"trials": 10**12}))
    grid = {"x_m": {"start": 0, "stop": 1e7, "step": 1}}
    with pytest.raises(ConfigError, match=r"test_object\.x_m: expected at most 10000 grid values along an axis"):
        parse_config(_with(test_object=grid))


def test_a_case_whose_stations_coincide_is_refused():
    same = [{"position_m": [11.4, 20, 2]}, {"position_m": [11.4, 20, 2.0000001]}]
    with pytest.raises(ConfigError, match=r"cases\[0\]: expected every two stations at least 1 mm apart"):
        parse_config(_with(case_stations=same))


def test_an_unknown_key_shows_its_value_cut_short():
    with pytest.raises(ConfigError) as err:
        parse_config(_with(extra_key=list(range(1000))))
    (line,) = [x for x in str(err.value).splitlines() if "extra_key" in x]
    assert "unknown key" in line and "..." in line and len(line) < 200


def test_a_config_states_only_what_differs_from_its_base(tmp_path):
    (tmp_path / "parent.yaml").write_text(yaml.safe_dump(MINIMAL | {"compare": {"seed": 3, "comparator_sigma_um": 4}}))
    child = tmp_path / "child.yaml"
    child.write_text("base: parent.yaml\nname: child\ncompare: {image_repetitions: 1}\n")
    cfg = load_config(child)
    assert cfg.name == "child" and len(cfg.cases) == len(MINIMAL["cases"])
    # mappings merge key by key: the base's compare settings stay, the child's are added
    assert (cfg.compare.seed, cfg.compare.comparator_sigma_um, cfg.compare.image_repetitions) == (3, 4.0, 1)
    loop = tmp_path / "loop.yaml"
    loop.write_text("base: loop.yaml\n")
    with pytest.raises(ConfigError, match="loops back"):
        load_config(loop)
    lost = tmp_path / "lost.yaml"
    lost.write_text("base: nowhere.yaml\n")
    with pytest.raises(ConfigError, match="nowhere.yaml: expected a YAML config file"):
        load_config(lost)


def test_paper_single_config_is_the_paper_config_with_one_image_repetition():
    from pathlib import Path

    configs = Path(__file__).resolve().parent.parent / "configs"
    paper, single = load_config(configs / "paper_table1.yaml"), load_config(configs / "paper_table1_single.yaml")
    assert single.compare.image_repetitions == 1 and single.cases == paper.cases and single.render == paper.render


def test_yaml_tags_are_not_executed(tmp_path):
    evil = tmp_path / "evil.yaml"
    evil.write_text("name: !!python/object/apply:os.system ['echo hi']\ncases: []\n")
    with pytest.raises(ConfigError, match=r"not valid YAML"):
        load_config(evil)


def test_paper_config_has_the_20_cases(paper_config):
    assert [c.name for c in paper_config.cases] == [str(i) for i in range(1, 21)]
    assert {c.camera for c in paper_config.cases[:10]} == {"P-31"}
    assert {c.camera for c in paper_config.cases[10:]} == {"C-120"}
    assert all(c.published is not None and c.published.sim_mm is not None for c in paper_config.cases)


# --- issue 18: what the config fuzzer (tests/config_fuzz.py) found at the boundary, one test per bug -------------


def test_deeply_nested_yaml_and_unreadable_scalars_are_refused(tmp_path):
    """PyYAML composes nodes recursively ("[[[...]]]" 3,000 deep was a RecursionError) and builds scalars that can
    fail (an integer of 5,000 digits, a date that does not exist): each is a ConfigError naming the problem."""
    cases = [
        ("deep.yaml", "cases: " + "[" * 3000 + "]" * 3000 + "\n", r"not valid YAML \(more than 32 levels of nesting"),
        ("digits.yaml", "x: " + "9" * 5000 + "\n", r"a value that cannot be read: Exceeds the limit \(4300 digits\)"),
        ("date.yaml", "name: 2001-02-30\n", r"a value that cannot be read: day is out of range for month\); fix:"),
    ]
    for name, text, pattern in cases:
        (tmp_path / name).write_text(text)
        with pytest.raises(ConfigError, match=pattern):
            load_config(tmp_path / name)
    ok = tmp_path / "nested_ok.yaml"  # the deepest a config goes is far inside the bound
    ok.write_text(yaml.safe_dump(_with(case_orientation={"method": "photos", "control": {"ids": [0, 30, 160, 199]}})))
    assert load_config(ok).cases[0].orientation.control.ids == (0, 30, 160, 199)


def test_a_grid_whose_extent_overflows_is_refused():
    """(stop - start) / step overflowed to inf and int() raised OverflowError; coordinates are bounded too."""
    tiny_step = {"x_m": {"start": -1e7, "stop": 1e7, "step": 5e-324}}
    with pytest.raises(ConfigError, match=r"test_object\.x_m: expected at most 10000 grid values along an axis, "
                                          r"found more than 1e308"):  # fmt: skip
        parse_config(_with(test_object=tiny_step))
    huge = {"x_m": {"start": -1e308, "stop": 1e308, "step": 1e307}}
    with pytest.raises(
        ConfigError, match=r"test_object\.x_m\.start: Input should be greater than or equal to -10000000"
    ):
        parse_config(_with(test_object=huge))


def test_a_preset_that_is_not_a_name_is_refused():
    """`preset: []` or `{}` raised TypeError (unhashable) while looking the preset up."""
    for preset in ([], {"a": 1}, 7):
        with pytest.raises(ConfigError, match=r"camera 'x': expected preset one of \['C-120', 'P-31'\], found "):
            parse_config(_with(cameras={"x": {"preset": preset}}, case_camera="x"))


def test_a_test_object_larger_than_the_marker_codes_is_refused():
    """Nine values on one axis and 10,000 on the other passed the per-axis bound and exhausted memory in predict's
    occlusion test (13 GiB for 30,000 targets): at most 1,000 targets (one ArUco code each) and 20 planes."""
    from pipeline.config import MAX_TARGETS
    from pipeline.testfield.plates import marker_count, plate_layout

    assert MAX_TARGETS == marker_count(plate_layout(parse_config(MINIMAL).test_object))
    big = {"planes_y_m": [0, 2, 3], "x_m": {"start": 0, "stop": 24, "step": 1}, "z_m": {"start": 0, "stop": 14,
                                                                                      "step": 1}}  # fmt: skip
    with pytest.raises(ConfigError, match=r"test_object: expected at most 1000 targets .* found 3 planes x 25 x 15 = "
                                          r"1125; fix: a coarser grid"):  # fmt: skip
        parse_config(_with(test_object=big))
    with pytest.raises(ConfigError, match=r"test_object\.planes_y_m: expected at most 20 planes, found 200"):
        parse_config(_with(test_object={"planes_y_m": list(range(-200, 0)), "z_m": {"start": 0, "stop": 0,
                                                                                    "step": 1}}))  # fmt: skip


def test_published_figures_are_positive_sigmas_and_counts():
    """A negative published sigma was written to comparison.csv as a negative paper_* column, and a zero one made
    the report's ratio against it infinite."""
    for figures, pattern in (({"sim_mm": [-1, 2, 3]}, r"published\.sim_mm\[0\]: Input should be greater than 0"),
                             ({"pre_mm": [0, 0, 0]}, r"published\.pre_mm\[0\]: Input should be greater than 0"),
                             ({"n_points": [-1, 5, 5]}, r"published\.n_points\[0\]: Input should be greater than or "
                                                        r"equal to 0")):  # fmt: skip
        with pytest.raises(ConfigError, match=pattern):
            parse_config(_with(case_published=figures))


def test_camera_sizes_and_lenses_outside_their_ranges_are_refused():
    """A pitch of 1e-6 um asked for 10^22 pixels, a format of 1 um for less than one (a CameraError once predict
    had started), a principal point 1 km off the format, and k1 = 1e300 overflowed every projection: all refused
    when the config is read, each with its range."""
    base = {"principal_distance_mm": 50, "format_mm": [36, 24], "pixel_pitch_um": 6}
    bad = [
        ({"pixel_pitch_um": 1e-6}, r"expected camera 'c': an image of 1 to 1000 Mpx, found 36000000000 x"),
        ({"format_mm": [0.001, 0.001]}, r"an image of 1 to 1000 Mpx, found 0 x 0 px"),
        ({"format_mm": [1e5, 1e5]}, r"format_mm: expected a positive width and height in mm \(at most 1000 each\)"),
        ({"principal_point_mm": [1e6, 0]}, r"expected principal_point_mm inside the format \(\|x\| <= 18"),
        ({"principal_distance_mm": 1e9}, r"principal_distance_mm: Input should be less than or equal to 10000"),
        ({"distortion": {"k1": 1e300}}, r"expected camera 'c': a lens whose distortion maps the film one to one"),
        # barrel distortion folding the image over inside the format: 1 + 3 k1 r^2 < 0 at the corner (r = 21.6 mm)
        ({"distortion": {"k1": -1e-3}}, r"a lens whose distortion maps the film one to one .* found -"),
        ({"distortion": {"b1": -1.0}}, r"distortion\.b1: Input should be greater than -1"),
    ]
    for change, pattern in bad:
        with pytest.raises(ConfigError, match=pattern):
            parse_config(_with(cameras={"c": base | change}, case_camera="c"))
    # a strong but one-to-one lens (configs/modern_camera.yaml's, 44 px at the corners) is a lens
    lens = {"k1": -2.5e-5, "k2": 2.0e-8, "p1": 1.0e-5, "p2": -6.0e-6}
    assert parse_config(_with(cameras={"c": base | {"distortion": lens}}, case_camera="c")).camera("c").distortion.k2
    with pytest.raises(ConfigError, match=r"cases\[0\] \('a'\): an image \(coverage_mm\) of 1 to 1000 Mpx, found "):
        parse_config(_with(cameras={"c": base}, case_camera="c", case_coverage_mm=[400, 400]) | {
            "cameras": {"c": base | {"pixel_pitch_um": 1}}})  # fmt: skip


def test_station_coordinates_and_angles_are_bounded():
    far = [{"position_m": [1e8, 20, 2]}, {"position_m": [12.6, 20, 2]}]
    with pytest.raises(
        ConfigError, match=r"stations\[0\]\.position_m\[0\]: Input should be less than or equal to 10000000"
    ):
        parse_config(_with(case_stations=far))
    spun = [{"position_m": [11.4, 20, 2], "rotation_deg": [1e9, 0, 0]}, {"position_m": [12.6, 20, 2]}]
    with pytest.raises(
        ConfigError, match=r"stations\[0\]\.rotation_deg\[0\]: Input should be less than or equal to 360"
    ):
        parse_config(_with(case_stations=spun))


def test_a_base_written_as_the_minimum_is_accepted():
    """Stations written 1 mm apart (15.772 and 15.773) subtract to 0.999999999999 mm and were refused with "found
    1 mm", a message that contradicts itself; the test allows the rounding, and a shorter base says by how much."""
    exact = [{"position_m": [15.772, 20, 2]}, {"position_m": [15.773, 20, 2]}]
    assert parse_config(_with(case_stations=exact)).cases[0].stations[1].position_m[0] == 15.773
    close = [{"position_m": [11.4, 20, 2]}, {"position_m": [11.40095, 20, 2]}]
    with pytest.raises(ConfigError, match=r"at least 1 mm apart \(the base\), found 0\.95 mm between"):
        parse_config(_with(case_stations=close))


# --- issue 18, item 4: a plane behind a station is an error ------------------------------------------------------


@pytest.mark.parametrize(
    ("stations", "pattern"),
    [
        # between the planes (Y = 0, 2, 3): plane 3 behind station 1
        ([{"position_m": [11.4, 2.5, 2]}, {"position_m": [12.6, 20, 2]}],
         r"station 1 .*found plane 3 \(Y = 3 m\) lies behind the station at \[11\.4, 2\.5, 2\.0\].*target depth down "
         r"to -0\.5 m.*fix: move the station to Y > 3 m \(in front of the plane\) or the plane below Y = 2\.5 m"),
        # behind every plane
        ([{"position_m": [11.4, 20, 2]}, {"position_m": [12.6, -5, 2]}],
         r"station 2 .*found plane 1 \(Y = 0 m\) lies behind the station"),
        # in front, but turned away from the object
        ([{"position_m": [11.4, 20, 2], "rotation_deg": [0, 180, 0]}, {"position_m": [12.6, 20, 2]}],
         r"station 1 .*plane 1 \(Y = 0 m\) lies behind .*fix: move the station in front of the plane or turn it "
         r"towards the test object"),
        # turned by 80 degrees: the far end of each plane is behind the camera
        ([{"position_m": [11.4, 20, 2]}, {"position_m": [12.6, 20, 2], "rotation_deg": [0, -80, 0]}],
         r"station 2 .*found plane 1 \(Y = 0 m\) lies partly behind \(\d+ of its 200 targets\) the station"),
    ],
    ids=["between-planes", "behind-all", "turned-away", "partly-behind"],
)  # fmt: skip
def test_a_plane_behind_a_station_is_refused_naming_the_case_station_plane_and_fix(stations, pattern):
    """A plane behind a station used to be predicted: its targets counted as "behind the camera" and, in the normal
    case, the present formulas took the negative distance Y0 - Y into a negative sigma."""
    with pytest.raises(ConfigError, match=r"cases\[0\] \('a'\): expected every test-object plane in front of "
                                          + pattern):  # fmt: skip
        parse_config(_with(case_stations=stations))


def test_a_station_just_in_front_of_every_plane_is_accepted():
    near = [{"position_m": [11.4, 3.001, 2]}, {"position_m": [12.6, 3.001, 2]}]
    assert parse_config(_with(case_stations=near)).cases[0].stations[0].position_m[1] == 3.001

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
    assert (cfg.render.spp, cfg.render.edge_spp) == (4, 4096)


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
            r"cases\[0\]\.stations: expected exactly 2 stations \(a stereo pair\), found 1",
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
    with pytest.raises(ConfigError, match=r"cases\[0\]: expected the two stations at least 1 mm apart"):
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

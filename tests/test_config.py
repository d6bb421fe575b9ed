"""Config validation: unknown keys, wrong types and out-of-range values name the key, value and range."""

from __future__ import annotations

import re

import pytest

from rfc import config
from rfc.errors import ConfigError
from rfc.experiments import PAPER_TOML, as_config, paper_config, with_changes
from rfc.setup import build

PAPER = PAPER_TOML.read_text()


def _replace(text, old, new):
    assert old in text, old
    return text.replace(old, new, 1)


def test_paper_config_loads_with_defaults():
    cfg = paper_config()
    assert cfg["sim"]["duration"] >= 60.0
    assert cfg["trajectory"]["centre"] == [3.12, 1.57] and cfg["trajectory"]["omega"] == 0.4
    assert cfg["camera"]["true"]["tilt_deg"] == 6.6
    assert cfg["tool"]["nominal_offset"] == [0.07, 0.0, 0.0]
    # the paper's values are kept beside the ones used
    assert cfg["paper"]["K_s"] == [0.0005, 0.0005] and cfg["paper"]["Z_hat_0_m"] == 1.3


def test_unknown_key_is_refused_with_the_allowed_ones():
    text = _replace(PAPER, "[gains]\n", "[gains]\nk_q = 1.0\n")
    with pytest.raises(ConfigError) as e:
        config.loads(text)
    assert e.value.key == "gains.k_q"
    assert "unknown key" in str(e.value) and "k_p" in str(e.value)


def test_unknown_table_is_refused():
    with pytest.raises(ConfigError, match="'gainz'"):
        config.loads(PAPER + "\n[gainz]\nx = 1\n")


@pytest.mark.parametrize(
    "old,new,key,allowed",
    [
        ("k_p = 1.0 ", 'k_p = "one" ', "gains.k_p", "a number"),
        ("k_p = 1.0 ", "k_p = -1.0 ", "gains.k_p", "> 0.0"),
        ("kappa = 0.6", "kappa = 1.2", "regions.kappa", "< 1.0"),
        ("N = 4", "N = 5", "regions.N", "even"),
        ("N = 4", "N = 2", "regions.N", ">= 4"),
        ("n_E = 4", "n_E = 3", "regions.n_E", "even"),
        ("dt = 0.001", "dt = 0.5", "sim.dt", "<= 0.1"),
        ('qr_dd = "filtered"', 'qr_dd = "magic"', "sim.qr_dd", "'filtered', 'exact'"),
        ('a = "auto"', "a = [1.8]", "regions.a", "2 finite numbers"),
        ("saturate = false", "saturate = 1", "sim.saturate", "true or false"),
        ("delta = 0.5", "delta = 0.0", "regions.delta", "> 0.0"),
    ],
)
def test_bad_values_name_key_value_and_range(old, new, key, allowed):
    with pytest.raises(ConfigError) as e:
        config.loads(_replace(PAPER, old, new))
    msg = str(e.value)
    assert e.value.key == key
    assert key in msg and allowed in msg
    value = new.split("=", 1)[1].split("#")[0].strip().strip('"')
    assert re.sub(r"\s", "", value.strip("[]")) in re.sub(r"\s", "", msg)


def test_missing_required_key():
    with pytest.raises(ConfigError, match="'trajectory.omega'.*required"):
        config.loads(_replace(PAPER, "omega = 0.4", ""))


def test_unreadable_file_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match="readable"):
        config.load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[gains\nk_p = 1")
    with pytest.raises(ConfigError, match="valid TOML"):
        config.load(bad)


def test_semantic_checks_at_build():
    # start outside the joint limits
    with pytest.raises(ConfigError, match="start.q.*joint 1 allows"):
        build(with_changes(paper_config(), {"start": {"q": [0.0, 3.0]}}))
    # external region leaving the sensor
    with pytest.raises(ConfigError, match="regions.a.*inside the sensor"):
        build(with_changes(paper_config(), {"regions": {"a": [4.0, 3.3]}}))
    # a non-SPD gain matrix
    with pytest.raises(ConfigError, match="gains.K_s.*positive definite"):
        build(with_changes(paper_config(), {"gains": {"K_s": [[1.0, 2.0], [2.0, 1.0]]}}))
    # xb_minus must lie below xb_plus
    with pytest.raises(ConfigError, match="regions.xb_minus"):
        with_changes(paper_config(), {"regions": {"xb_minus": [5.0, -1.4], "xb_plus": [4.74, 4.54]}})


def test_as_config_accepts_path_text_and_dict():
    a = as_config(PAPER_TOML)
    b = as_config(PAPER)
    c = as_config({k: v for k, v in a.items() if not k.startswith("_")})
    assert a["gains"] == b["gains"] == c["gains"]

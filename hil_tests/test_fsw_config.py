"""FSW configuration: precedence CLI > env > TOML > defaults, and errors a person can act on."""
import math

import pytest

from firmware_sim.config import ConfigError, FSWConfig, load_config


def test_defaults_are_the_papers():
    c = FSWConfig()
    assert (c.q, c.p0_inv, c.step_s, c.sigma_tam_sc_nt) == (1e-12, 1e-8, 0.005, 50.0)
    assert (c.v_tilde_threshold, c.power_threshold_w, c.mode) == (0.1, 0.0, "active")
    # circular 650 km: w0 = sqrt(mu/a^3), period ~ 97.7 min
    assert 2 * math.pi / c.omega0_resolved_rad_s / 60 == pytest.approx(97.7, abs=0.1)


def test_precedence(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text('[fsw]\nmode = "open"\nv_tilde_threshold = 0.3\nstep_s = 0.01\n')
    env = {"EDT_FSW_V_TILDE_THRESHOLD": "0.2", "EDT_FSW_SAFE_CLOSED": "false"}
    c = load_config(str(toml), env=env, overrides={"step_s": 0.02, "mode": None})
    assert c.mode == "open"                 # TOML (CLI None = not given)
    assert c.v_tilde_threshold == 0.2       # env beats TOML
    assert c.step_s == 0.02                 # CLI beats TOML
    assert c.safe_closed is False


@pytest.mark.parametrize("text,match", [
    ('[fsw]\nmode = "auto"\n', "mode must be passive, active or open"),
    ('[fsw]\nstep_s = -1\n', "step_s must be a positive number"),
    ('[fsw]\nstepsize = 0.1\n', "unknown key 'stepsize'"),
    ('[fsw]\nq = "lots"\n', "q must be a float"),
    ('[fsw\n', "not valid TOML"),
])
def test_bad_toml_values_name_the_field(tmp_path, text, match):
    toml = tmp_path / "bad.toml"
    toml.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config(str(toml), env={})


def test_missing_file_and_bad_env():
    with pytest.raises(ConfigError, match="does not exist"):
        load_config("/nonexistent/x.toml", env={})
    with pytest.raises(ConfigError, match="environment EDT_FSW_WARMUP_CYCLES"):
        load_config(None, env={"EDT_FSW_WARMUP_CYCLES": "ten"})

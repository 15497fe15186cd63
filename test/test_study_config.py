"""A study's settings from a file (--config) and from the flags generated for every key of config.json."""
import json
from pathlib import Path

import pytest

from mpr_ros.studies.config import SECTIONS, StudyConfig, settings_of
from mpr_ros.study import _OWN_FLAGS, build_parser, config_from_args

REPO = Path(__file__).resolve().parent.parent
# Studies whose config.json has every key of today's StudyConfig (older ones lack the keys added since).
COMPLETE = ("push_200k_oracle", "push_z_layernorm", "keep_oracle", "football_oracle")


def config(*argv):
    return config_from_args(build_parser().parse_args(["--out", "/tmp/unused", *argv]))


@pytest.mark.parametrize("study", COMPLETE)
def test_a_studys_config_json_given_as_config_is_that_study_again(study):
    path = REPO / "results" / study / "config.json"
    stored = json.loads(path.read_text())
    assert set(stored) == set(StudyConfig().to_dict()), "not a complete config.json"
    assert config("--config", str(path)).to_dict() == stored  # the env comes from the file too


@pytest.mark.parametrize("argv, study", [(["--preset", "paper"], "push"),
                                         (["--env", "keep", "--preset", "paper"], "keep")])
def test_the_commands_that_wrote_the_committed_studies_give_their_configs(argv, study):
    stored = StudyConfig.from_dict(json.loads((REPO / "results" / study / "config.json").read_text()))
    assert config(*argv).to_dict() == stored.to_dict()


def _another(value, setting):
    """A valid value other than ``value``, as a flag's text; None for the opponents (YAML of the env's own
    shapes)."""
    if setting.metavar == "YAML":
        return None
    if setting.metavar.endswith("|none"):
        return "none", None
    if isinstance(value, bool):
        return str(not value).lower(), not value
    if isinstance(value, int):
        return str(value + 1), value + 1
    if isinstance(value, float):
        return repr(value / 2), value / 2
    if isinstance(value, list) and all(isinstance(v, int) for v in value):
        return ",".join(str(v + 1) for v in value), [v + 1 for v in value]
    return None


@pytest.mark.parametrize("env, section", [("push", ""), ("push", "dqn"), ("keep", "ppo")])
def test_every_setting_without_a_flag_of_its_own_has_a_generated_one_that_sets_it(env, section):
    base = config("--env", env).to_dict()
    settings = settings_of(section)
    generated = [k for k in settings if k not in _OWN_FLAGS[section]]
    assert set(generated) | _OWN_FLAGS[section] == set(base[section] if section else
                                                       (k for k in base if k not in SECTIONS))
    for key in generated:
        before = base[section][key] if section else base[key]
        change = _another(before, settings[key])
        if change is None:
            continue
        flag = "--" + (f"{section}." if section else "") + key.replace("_", "-")
        after = config("--env", env, flag, change[0]).to_dict()
        assert (after[section][key] if section else after[key]) == change[1], flag


def test_the_flag_beats_the_file_and_the_file_beats_the_preset(tmp_path):
    f = tmp_path / "study.toml"
    f.write_text('env = "push"\ntest_episodes = 20\nseeds = [3, 4]\n'
                 '[dqn]\nlearning_rate = 5e-4\nbatch_size = 32\n[dqn.phi]\nhidden_size = 64\n')
    cfg = config("--config", str(f), "--dqn.batch-size", "16", "--seeds", "7")
    assert (cfg.test_episodes, cfg.seeds, cfg.dqn.learning_rate, cfg.dqn.batch_size) == (20, (7,), 5e-4, 16)
    assert cfg.dqn.phi.hidden_size == 64
    assert config("--config", str(f), "--preset", "demo").test_episodes == 20


def test_a_yaml_file_holds_the_same_settings(tmp_path):
    f = tmp_path / "study.yaml"
    f.write_text("env: keep\nppo:\n  hidden_sizes: [16, 16, 16]\n  target_kl: null\n"
                 "train_opponents: [[0.0, 0.5, 0.5], [3.14, 0.5, 0.5]]\n")
    cfg = config("--config", str(f))
    assert (cfg.env, cfg.ppo.hidden_sizes, cfg.ppo.target_kl) == ("keep", (16, 16, 16), None)
    assert cfg.train_opponents == ((0.0, 0.5, 0.5), (3.14, 0.5, 0.5))


@pytest.mark.parametrize("text, match", [
    ("test_epsiodes = 20", r"unknown setting 'test_epsiodes'; expected one of: .*test_episodes"),
    ("[dqn]\nlr = 0.1", r"unknown setting 'dqn.lr'; expected one of: .*dqn.learning_rate"),
    ("[dqn.phi]\nlayers = 3", r"unknown setting 'dqn.phi.layers'; expected one of: .*dqn.phi.hidden_size"),
    ("[dqn]\nbatch_size = 3.5", r"setting dqn.batch_size: expected an integer, got 3.5"),
    ("[dqn]\nbatch_size = true", r"setting dqn.batch_size: expected an integer, got True"),
    ('[ppo]\nhidden_sizes = [1, 2]', r"setting ppo.hidden_sizes: expected a list of 3 integers"),
    ("dqn = 3", r"setting dqn: expected a mapping of its keys, got 3"),
    ('[dqn]\nz_input = "scaled"', r"z_input must be one of raw, layernorm"),
    ("test_episodes = 0", r"test_episodes must be >= 1, got 0"),
    ("test_episodes = ", r"not valid TOML"),
])
def test_a_bad_file_is_refused_naming_the_key_and_what_it_takes(tmp_path, text, match):
    f = tmp_path / "study.toml"
    f.write_text(text + "\n")
    with pytest.raises(ValueError, match=match):
        config("--config", str(f))


@pytest.mark.parametrize("argv, match", [
    (["--dqn.batch-size", "many"], r"setting dqn.batch_size: expected an integer, got 'many'"),
    (["--ppo.clip-coef", "0.1"], r"--ppo.\* is for the PPO envs; push trains dqn, whose settings are --dqn"),
    (["--env", "keep", "--z-input", "layernorm"], r"--z-input is for the DQN envs; keep trains ppo"),
    (["--config", "/nonexistent/study.toml"], r"--config /nonexistent/study.toml: cannot read it"),
])
def test_a_bad_flag_is_refused_naming_it(argv, match):
    with pytest.raises(ValueError, match=match):
        config(*argv)


def test_a_settings_file_must_be_a_mapping_of_a_known_format(tmp_path):
    (tmp_path / "a.yaml").write_text("- 1\n- 2\n")
    (tmp_path / "a.ini").write_text("x=1\n")
    with pytest.raises(ValueError, match="expected a mapping of settings, got list"):
        config("--config", str(tmp_path / "a.yaml"))
    with pytest.raises(ValueError, match=r"expected a .toml, .yaml, .yml or .json file"):
        config("--config", str(tmp_path / "a.ini"))


def test_the_opponents_flags_take_yaml():
    assert config("--env", "football", "--unseen-opponents", "[3, 4]").unseen_opponents == (3, 4)

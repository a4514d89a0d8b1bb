"""casmm.commands._common: the helpers every sub-command shares."""

import json

import pytest

from casmm.commands._common import (gains_from_option, out_dir, print_metrics, progress_printer,
                                    scenario_for_condition)
from casmm.control.gains import Gains, ModelBasedGains
from casmm.errors import CliError


def test_gains_from_option_paper_none_and_files(tmp_path):
    assert gains_from_option(None) == (None, {})
    assert gains_from_option("paper") == (Gains.paper(), {"source": "paper (Table 5)"})
    f = tmp_path / "g.json"
    Gains(k=10).to_file(f, tool="casmm tune", seed=3)
    gains, prov = gains_from_option(str(f))
    assert gains.k == (10.0, 10.0, 10.0) and prov == {"source": str(f), "tool": "casmm tune", "seed": 3}
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps({"K_p": 1, "K_v": 2, "K_f": 1}))
    assert gains_from_option(str(bare), "model-based") == (ModelBasedGains(K_p=1, K_v=2, K_f=1), {"source": str(bare)})


@pytest.mark.parametrize("content,controller,match", [
    ({"controller": "model-based", "gains": {"K_p": 1, "K_v": 2, "K_f": 1}}, "robust",
     "written for controller 'model-based', not 'robust'"),
    ({"K_p": 1, "K_v": 2, "K_f": 1}, "robust", "for the robust controller"),
    (None, "robust", "not found"),
    ("paper", "model-based", "robust controller only"),
])
def test_gains_from_option_errors_are_one_line_cli_errors(tmp_path, content, controller, match):
    if content == "paper":
        spec = "paper"
    else:
        spec = str(tmp_path / "g.json")
        if content is not None:
            (tmp_path / "g.json").write_text(json.dumps(content))
    with pytest.raises(CliError, match=match) as exc:
        gains_from_option(spec, controller)
    assert "\n" not in str(exc.value)


def test_out_dir_creates_and_rejects(tmp_path):
    assert out_dir(str(tmp_path / "a" / "b")).is_dir()
    assert not list((tmp_path / "a" / "b").iterdir())  # the write probe is removed
    with pytest.raises(CliError, match="--gains-out /proc/x: folder is not writable"):
        out_dir("/proc/x", option="--gains-out")


def test_print_metrics_table_and_json(capsys):
    m = {"rmse_x": 0.0197459, "tec": 73.1265, "other": 1}
    print_metrics(m, ("rmse_x", "tec"), as_json=False)
    assert capsys.readouterr().out == "rmse_x             0.0197459\ntec                73.1265\n"
    print_metrics(m, ("rmse_x", "tec"), as_json=True)
    assert json.loads(capsys.readouterr().out) == {"rmse_x": 0.0197459, "tec": 73.1265}


def test_scenario_for_condition():
    from casmm.scenario import Scenario

    assert scenario_for_condition("0").name == Scenario.nominal().name
    assert scenario_for_condition("2").name == Scenario.paper(2).name


def test_progress_printer(capsys):
    assert progress_printer("tune", quiet=True) is None
    progress_printer("tune", quiet=False)("step 1")
    assert capsys.readouterr().err == "casmm tune: step 1\n"

"""CLI conventions (issue 11, docs/cli.md): --version, exit statuses, --json stamps, gains-file schema."""

import json
import math

import pytest

from casmm import __version__
from casmm.cli import main
from casmm.control.gains import (
    GAINS_SCHEMA,
    Gains,
    ModelBasedGains,
    decode_nonfinite,
    encode_nonfinite,
    read_gains_file,
)
from casmm.errors import ConfigError, DivergenceError


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out == f"casmm {__version__}\n"


def test_report_json_is_stamped(capsys):
    assert main(["report", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert (data["schema"], data["casmm_version"], data["params"]) == ("casmm-report-1", __version__, "paper")
    assert any("tip height" in line for line in data["lines"])


def test_nonfinite_encoding_round_trips():
    obj = {"a": [math.nan, math.inf, -math.inf, 1.5], "b": (1, True, None, "x")}
    enc = encode_nonfinite(obj)
    assert enc == {"a": ["NaN", "Infinity", "-Infinity", 1.5], "b": [1, True, None, "x"]}
    back = decode_nonfinite(json.loads(json.dumps(enc, allow_nan=False)))
    assert math.isnan(back["a"][0]) and back["a"][1:] == [math.inf, -math.inf, 1.5]


def test_gains_file_schema_written_and_read_back(tmp_path):
    f = tmp_path / "g.json"
    Gains(k=10).to_file(f, objective_value=math.inf, tool="test")
    data = json.loads(f.read_text())   # strict JSON: no bare Infinity token
    assert (data["schema"], data["casmm_version"], data["objective_value"]) == (GAINS_SCHEMA, __version__, "Infinity")
    gains, prov = read_gains_file(f)
    assert gains == Gains(k=10) and prov["objective_value"] == math.inf
    # an old file (no stamp), and a bare mapping with the stamp keys
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"gains": Gains.paper().to_dict()}))
    assert read_gains_file(old)[0] == Gains.paper()
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps({"schema": GAINS_SCHEMA, "casmm_version": "0.0.1", **Gains.paper().to_dict()}))
    assert read_gains_file(bare)[0] == Gains.paper()
    mb = tmp_path / "mb.json"
    ModelBasedGains().to_file(mb)
    assert read_gains_file(mb, "model-based")[0] == ModelBasedGains()
    with pytest.raises(ConfigError, match="written for controller 'model-based'"):
        read_gains_file(mb)


@pytest.mark.parametrize("content,match", [
    ({"schema": "casmm-gains-2", "gains": Gains.paper().to_dict()}, "newer than this casmm"),
    ({"schema": "other-1", "gains": Gains.paper().to_dict()}, "is not a casmm gains file"),
    ({"gains": {**Gains.paper().to_dict(), "k": "NaN"}}, "finite"),
    ({"gains": [1, 2]}, '"gains" must be a JSON object'),
])
def test_gains_reader_refusals(tmp_path, content, match):
    f = tmp_path / "g.json"
    f.write_text(json.dumps(content))
    with pytest.raises(ConfigError, match=match):
        read_gains_file(f)


@pytest.mark.parametrize("path,match", [("", "empty name"), ("a" * 256 + ".json", "261 bytes long"),
                                        ("a\0b", "NUL byte")])
def test_gains_reader_bad_paths(path, match):
    with pytest.raises(ConfigError, match=match):
        read_gains_file(path)


def test_divergence_exits_3(monkeypatch, capsys):
    import casmm.loop

    class Diverging:
        def __init__(self, *a, **k):
            pass

        def run(self, backend):
            raise DivergenceError("diverged at t = 1.234 s: |x| > 1e6")

    monkeypatch.setattr(casmm.loop, "ClosedLoop", Diverging)
    assert main(["simulate"]) == 3
    assert capsys.readouterr().err == "casmm simulate: error: diverged at t = 1.234 s: |x| > 1e6\n"


def test_tune_infeasible_exits_4_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "g.json"
    argv = ["tune", "--objective", "bound", "--certificate", "analytic", "--time-limit", "0.1", "--quiet",
            "--max-peak-torque", "250", "--out", str(out), "--json"]
    assert main(argv) == 4
    cap = capsys.readouterr()
    assert not out.exists() and cap.err.count("\n") == 1 and "not written (add --write-infeasible" in cap.err
    report = json.loads(cap.out)
    assert (report["schema"], report["feasible"], report["out"]) == ("casmm-tune-1", False, None)
    assert main([*argv, "--write-infeasible"]) == 4 and out.exists()
    assert json.loads(out.read_text())["objective_value"] == "Infinity"


def test_verify_require_valid_exits_4(monkeypatch, capsys):
    import casmm.theory

    def fake(gains, scenario, **kw):
        return {"certificates": {"analytic": {"valid": False}}, "curves": []}

    monkeypatch.setattr(casmm.theory, "verify", fake)
    assert main(["verify", "--certificates", "analytic", "--json", "--quiet"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["schema"] == "casmm-verify-1" and data["valid_certificates"] == [] and "curves" not in data
    assert main(["verify", "--certificates", "analytic", "--json", "--quiet", "--require-valid"]) == 4
    assert "no certificate of analytic is valid" in capsys.readouterr().err


def test_tune_choices_are_the_theory_registries():
    from casmm.commands.tune import CERTIFICATE_CHOICES, OBJECTIVE_CHOICES
    from casmm.theory import CERTIFICATES, OBJECTIVES

    assert OBJECTIVE_CHOICES == tuple(OBJECTIVES) and CERTIFICATE_CHOICES == tuple(CERTIFICATES)


def test_every_command_has_json():
    from casmm.cli import COMMANDS, command_name
    from tests.reliability.test_fuzz_cli import _subparser

    for mod in COMMANDS:
        name = command_name(mod)
        assert "--json" in _subparser(name)._option_string_actions, name


def test_verify_separates_valid_from_proved(monkeypatch, capsys):
    """A certificate valid on sampled constants is listed as valid on the estimates only; one on proved constants
    is valid and proved (issue 15: every "valid" a report shows is proved), and --require-valid counts only it."""
    import casmm.theory
    from casmm.theory.certificates.base import Certificate

    def fake(gains, scenario, **kw):
        sampled = Certificate("analytic", True, 0.1, 0.0, 0.2, True, method="optimized").to_dict()
        proved = Certificate("sdp", True, 0.1, 0.0, 0.2, True, method="rigorous").to_dict()
        return {"certificates": {"analytic": sampled, "sdp": proved}, "curves": []}

    monkeypatch.setattr(casmm.theory, "verify", fake)
    assert main(["verify", "--certificates", "analytic,sdp", "--json", "--quiet"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["valid_certificates"] == data["proved_certificates"] == ["sdp"]
    assert data["valid_on_estimates_certificates"] == ["analytic", "sdp"]
    assert data["certificates"]["analytic"]["rigorous"] is False and data["certificates"]["analytic"]["valid"] is False
    assert main(["verify", "--certificates", "analytic", "--json", "--quiet", "--require-valid"]) == 0
    capsys.readouterr()

    def sampled_only(gains, scenario, **kw):
        return {"certificates": {"analytic": Certificate("analytic", True, 0.1, 0.0, 0.2, True,
                                                         method="optimized").to_dict()}, "curves": []}

    monkeypatch.setattr(casmm.theory, "verify", sampled_only)
    assert main(["verify", "--certificates", "analytic", "--json", "--quiet", "--require-valid"]) == 4
    assert "valid (proved)" in capsys.readouterr().err

"""The report: files, summary keys, the CLI exit status, and a good report never damaged."""

from __future__ import annotations

import json

import pytest

from lavctl.cli import main


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("r") / "report"
    assert main(["report", "--out", str(out)]) == 0
    return out


def test_the_report_has_its_page_figures_data_and_summary(report):
    html = (report / "index.html").read_text()
    for name in ("rotor_curves", "servo_step_yaw", "servo_step_roll", "bode_pitch", "bode_roll", "bode_yaw",
                 "step_pitch", "step_yaw", "reachable_cog", *[f"pattern_{p}" for p in range(1, 9)]):
        assert (report / "figures" / f"{name}.png").stat().st_size > 5_000
        assert (report / "figures" / f"{name}.svg").is_file()
        assert f'alt="{name}"' in html  # embedded in the page
    assert html.count("data:image/png;base64,") >= 17
    for name in ("parameters", "table4_metrics", "bode_pitch", "measured_response_yaw", "step_yaw"):
        assert (report / "data" / f"{name}.csv").is_file()
    s = json.loads((report / "summary.json").read_text())
    for axis in ("pitch", "roll", "yaw"):
        for gains in ("table3", "tuned"):
            a = s["axes"][axis][gains]
            assert {"phase_margin_deg", "gain_margin_db", "crossover_rad_s", "disk_margin"} <= set(a)
        assert {"table3_nonlinear", "tuned_nonlinear", "tuned_gains"} <= set(s["tuning"][axis])
    assert sorted(s["table4"], key=int) == [str(p) for p in range(1, 9)]
    for p, entry in s["table4"].items():
        assert {"rise_time_s", "settling_time_s", "max_tail_error_deg"} <= set(next(iter(entry["metrics"].values())))
    assert s["elapsed_s"] < 180  # the 2 minutes, with room for a first compile on a slow runner
    # The tuned yaw flies pattern 7 at least twice as fast as Table 3 (same claim as the tuning tests).
    t = s["tuning"]["yaw"]
    assert t["tuned_nonlinear"]["settling_time_s"] < 0.5 * t["table3_nonlinear"]["settling_time_s"]


def test_text_from_the_model_file_is_escaped_in_the_page():
    from types import SimpleNamespace

    from lavctl.report import _render

    hostile = "<script>alert(1)</script> & co"
    record = SimpleNamespace(name="leg.hip_x", value=0.345, unit="m", source=hostile)
    html = _render({"vehicle": hostile, "description": hostile, "elapsed_s": 1.0, "pose_roll_deg": 30.0,
                    "parameters": [record]})
    assert "<script>" not in html
    assert html.count("&lt;script&gt;alert(1)&lt;/script&gt; &amp; co") == 4  # title, heading, description, table


def test_bad_output_and_gains_fail_cleanly(tmp_path, capsys):
    afile = tmp_path / "file"
    afile.write_text("x")
    assert main(["report", "--out", str(afile)]) == 1
    assert "exists and is not a directory" in capsys.readouterr().err
    bad = tmp_path / "gains.toml"
    bad.write_text("[pitch]\nkp = 1\nkd = -2\n[roll]\nkp = 1\nkd = 1\n[yaw]\nkp = 1\nkd = 1\n")
    assert main(["report", "--gains", str(bad), "--out", str(tmp_path / "r")]) == 1
    assert "pitch.kd: must be a finite non-negative number" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_a_failed_run_leaves_the_good_report_as_it_was(tmp_path, monkeypatch, vehicle):
    import lavctl.report as rep

    out = tmp_path / "reports"
    out.mkdir()
    (out / "index.html").write_text("the good report")

    def broken(*args, **kwargs):
        (args[1].folder / "half.txt").write_text("half written")
        raise RuntimeError("interrupted")

    monkeypatch.setattr(rep, "_write_all", broken)
    with pytest.raises(RuntimeError, match="interrupted"):
        rep.build_report(vehicle, out)
    assert (out / "index.html").read_text() == "the good report"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["reports"]  # no temporary folder left behind


def test_a_new_report_keeps_what_else_the_folder_holds(tmp_path, monkeypatch, vehicle):
    import lavctl.report as rep

    out = tmp_path / "reports"
    out.mkdir()
    (out / "README.md").write_text("generated reports land here")
    (out / "index.html").write_text("the old report")
    (out / "figures").mkdir()
    (out / "figures" / "pattern_1_nlp.png").write_bytes(b"from analysis/table4_flights.py")
    (out / "figures" / "x.png").write_bytes(b"the old report's figure")

    def quick(vehicle, writer, *args):
        (writer.folder / "figures" / "x.png").write_bytes(b"png")
        return {}, {}

    monkeypatch.setattr(rep, "_write_all", quick)
    monkeypatch.setattr(rep, "_render", lambda context: "the new report")
    rep.build_report(vehicle, out)
    assert (out / "index.html").read_text() == "the new report"
    assert (out / "README.md").read_text() == "generated reports land here"
    assert (out / "figures" / "pattern_1_nlp.png").read_bytes() == b"from analysis/table4_flights.py"
    assert (out / "figures" / "x.png").read_bytes() == b"png"  # the report's own file is replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["reports"]

"""The tracked-gyro EKF in the registry and as the EKF the suite judges against Table III."""

from __future__ import annotations

from dataclasses import replace

from agrinav import pipeline as be
from agrinav.backend import StreamSetup
from agrinav_ekf import EkfConfig
from compare import paper_suite as su
from compare.suite import Spread


def _spread(*v: float) -> Spread:
    return Spread.of(list(v))


def _drive(rel: dict[str, float]) -> su.DriveSummary:
    return su.DriveSummary(
        "random", su.PAPER_TABLE_III["random"],
        abs_pct={k: _spread(40.0) for k in rel}, rel_pct={k: _spread(v) for k, v in rel.items()},
        abs_cep95_m={}, rel_cep95_m={}, by_sigma={},
        heading_95_deg={k: _spread(1.0) for k in rel}, failures={})


def test_registry_gives_the_named_tuning(sim_run):
    est = be.batch_backend("ekf-tracked")
    assert est.name == "ekf-tracked"
    assert est.config == EkfConfig.tracked_gyro()
    assert est.config.gyro_bias_tau_s > 0 and est.config.q_heading_rad < EkfConfig().q_heading_rad
    assert be.batch_backend("ekf").config == EkfConfig()  # the paper's defaults stay
    from agrinav.runformat import read_run

    stream = be.prepare_stream(read_run(sim_run)).stream
    st = be.streaming_backend("ekf-tracked", StreamSetup.of(stream))
    assert st.name == "ekf-tracked" and st.cfg == EkfConfig.tracked_gyro()


def test_suite_judges_the_tracked_ekf_and_reports_the_paper_one_beside_it():
    backends = ("gps", "ekf", "ekf-tracked", "fg")
    # random: paper 75.7, allowed down to 65.7
    lines, short = su.judge(_drive({"ekf": 50.0, "ekf-tracked": 70.0, "fg": 75.0}), backends)
    text = "\n".join(lines)
    assert not short
    assert "ekf-tracked" in lines[0] and "— met" in lines[0]
    assert "falls short of the paper's 75.7 % by 25.7 pp" in text
    assert "not judged" in text
    # the smoother is held to both EKFs
    assert "smoother (fg) relative improvement 75.0 % >= ekf-tracked's 70.0 % — met" in text
    assert "smoother (fg) relative improvement 75.0 % >= ekf's 50.0 % — met" in text
    lines, short = su.judge(_drive({"ekf": 50.0, "ekf-tracked": 70.0, "fg": 60.0}), backends)
    assert short  # above the paper-tuned EKF but below the tuned one
    assert any("below ekf-tracked's 70.0 % by 10.0 pp" in x for x in lines)
    lines, short = su.judge(_drive({"ekf": 70.0, "ekf-tracked": 60.0, "fg": 80.0}), backends)
    assert short  # the judged one is short, whatever the paper-tuned one does
    assert su.judged_ekf(("gps", "ekf")) == "ekf"
    assert su.judged_ekf(("gps", "fg")) is None


def test_tracked_tuning_is_a_valid_config():
    cfg = EkfConfig.tracked_gyro()
    assert replace(cfg) == cfg
    assert cfg.q_heading_untracked_rad == EkfConfig().q_heading_rad


def test_a_met_figure_inside_the_seed_spread_is_called_fragile():
    d = su.DriveSummary(
        "road", su.PAPER_TABLE_III["road"], abs_pct={}, abs_cep95_m={}, rel_cep95_m={},
        rel_pct={"ekf-tracked": _spread(20.0, 60.0, 50.0)}, by_sigma={}, heading_95_deg={},
        failures={})
    lines, short = su.judge(d, ("gps", "ekf-tracked"))
    assert not short  # mean 43.3 >= 37.4
    assert "— met; but the margin (5.9 pp) is inside the spread over seeds (±20.8 pp)" \
        in lines[0]

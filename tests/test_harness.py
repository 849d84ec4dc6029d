"""taps_gym.deploy.harness: one runner for both transports, and no global state left changed."""

from __future__ import annotations

import sys

import pytest
from taps_gym.deploy import harness


def test_switch_interval_is_restored_also_on_error():
    before = sys.getswitchinterval()
    with harness.switch_interval(0.0007):
        assert sys.getswitchinterval() == pytest.approx(0.0007)
    assert sys.getswitchinterval() == before
    with pytest.raises(RuntimeError), harness.switch_interval(0.0009):
        raise RuntimeError("boom")
    assert sys.getswitchinterval() == before


def test_a_virtual_run_shortens_the_switch_interval_only_while_it_runs(tmp_path, monkeypatch):
    from taps_gym.deploy import loop

    before = sys.getswitchinterval()
    seen = []
    real_run = loop.DeployLoop.run

    def spy(self):
        seen.append(sys.getswitchinterval())
        return real_run(self)

    monkeypatch.setattr(loop.DeployLoop, "run", spy)
    run = harness.run_closed_loop("virtual", tmp_path, duration=0.3, car_log=False, log=False)
    assert run.deploy["exit_code"] == 0, run.deploy
    assert run.transport == "virtual" and run.deploy_log is None and run.car_log is None
    assert seen == [pytest.approx(harness.VIRTUAL_SWITCH_INTERVAL)]
    assert sys.getswitchinterval() == before


def test_the_deploy_loop_failing_still_restores_the_interval(tmp_path, monkeypatch):
    from taps_gym.deploy import loop

    before = sys.getswitchinterval()

    def broken(self):
        raise OSError("bus gone")

    monkeypatch.setattr(loop.DeployLoop, "run", broken)
    with pytest.raises(OSError, match="bus gone"):
        harness.run_closed_loop("virtual", tmp_path, duration=0.3, car_log=False, log=False, timeout=3.0)
    assert sys.getswitchinterval() == before


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"transport": "serial"}, r"unknown transport 'serial' \(allowed: virtual, socketcand\)"),
        ({"transport": "virtual", "runtime": "go"}, r"unknown runtime 'go'"),
        ({"transport": "virtual", "runtime": "rust"}, r"use transport 'socketcand'"),
    ],
)
def test_bad_arguments_name_what_is_allowed(tmp_path, kwargs, match):
    transport = kwargs.pop("transport")
    with pytest.raises(ValueError, match=match):
        harness.run_closed_loop(transport, tmp_path, **kwargs)

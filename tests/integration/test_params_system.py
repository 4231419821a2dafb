"""Live parameters on a real distributed system: --param-at bit for bit in lockstep, `upaa param` live."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from tests.integration.realtime import cfg, wait_until
from upaa.common.wire import codec
from upaa.common.wire.messages import ParamChange
from upaa.services.runs.distributed import System, run_distributed
from upaa.services.runs.inprocess import first_divergence, run_inprocess
from upaa.services.shell import client

pytestmark = pytest.mark.integration

SPECS = ["300:controller.beta_p=[0, 160, 0, 0, 0, 0]", "400:task.speed=0.13", "500:controller.p_max=0.8",
         "520:controller.beta_c=[0, 0.8, 0, 0, 0, 0]", "600:supervisor.tcp_speed_max=0.4"]  # fmt: skip


def test_param_at_gives_the_same_run_in_lockstep_as_in_process_bit_for_bit():
    c = cfg('robot.env="pointmass"', "task.distance=0.2", f"scenario.params_at={json.dumps(SPECS)}")
    local, remote = run_inprocess(c, record_digests=True), run_distributed(c, "lockstep")
    assert first_divergence(local.digests, remote.digests) is None
    plain = run_inprocess(cfg('robot.env="pointmass"', "task.distance=0.2"), record_digests=True)
    assert first_divergence(local.digests, plain.digests) == 300  # the control: the first change, at its tick
    sha = "telemetry_sha256"  # the run's one hash agrees exactly where the ticks do
    assert local.summary[sha] == remote.summary[sha] != plain.summary[sha]
    assert remote.series["p_plus"][-1, 1] <= 0.8  # row k holds limits(k - 1)


def test_param_set_on_a_running_system_names_its_tick_in_the_reply_the_telemetry_and_the_record():
    still = ['robot.env="pointmass"', "task.speed=0.0", "task.duration_s=600"]
    with System(cfg(*still), "realtime") as system:
        ep, rid = system.endpoint, system.cfg.robot.id
        changes: list[ParamChange] = []
        system.session.declare_subscriber(
            system.keys.param_change("controller"),
            lambda s: changes.append(codec.decode(ParamChange, s.payload.to_bytes())),
        )
        wait_until(system, lambda: system.collector.telemetry, 60.0, "the first telemetry")
        rows = {(p["key"], p["service"]): p for p in client.param_list(ep, rid)}
        assert rows[("controller.beta_p", "controller")]["value"] == [0.0, 80.0, 0.0, 0.0, 0.0, 0.0]
        assert {s for k, s in rows if k == "controller.p_max"} == {"supervisor", "estimator"}
        (reply,) = client.param_set(ep, rid, "controller.beta_p", "[0, 120, 0, 0, 0, 0]", ramp_s=0.2)
        assert reply["accepted"] and reply["ramp_s"] == 0.2 and reply["value"][1] == 120.0, reply
        tel = wait_until(
            system, lambda: (t := newest_telemetry(system)).seq > reply["tick"] and t, 5.0, "telemetry"
        )
        assert tel.param_tick == reply["tick"]
        wait_until(system, lambda: changes, 5.0, "the ParamChange")
        assert (changes[0].seq, changes[0].key, json.loads(changes[0].value)[1]) == (
            reply["tick"],
            "controller.beta_p",
            120.0,
        )
        time.sleep(0.3)  # the ramp is done: list shows the new value
        rows = {(p["key"], p["service"]): p for p in client.param_list(ep, rid)}
        assert rows[("controller.beta_p", "controller")]["value"][1] == 120.0
        (bad,) = client.param_set(ep, rid, "controller.delta", "1000")
        assert not bad["accepted"] and bad["reason"] == "controller.delta must be in [0.0, 100.0], got 1000"
        # a wildcard query reaches the command queryables too; they answer their exact key only
        answers = client.ask(ep, f"upaa/{rid}/controller/*", {}, 3.0) + client.ask(
            ep, f"upaa/{rid}/*/params/*", {}, 3.0
        )
        assert [a["service"] for a in answers] == ["controller"] and "params" in answers[0], (
            answers
        )  # the list
        status = next(r.status for r in client.status(ep, rid) if r.service == "controller")
        assert status["metrics"]["param_tick"] == reply["tick"]
        assert np.isfinite(status["metrics"]["ft_bias_y_n"])


def newest_telemetry(system: System):
    return system.collector.telemetry[max(system.collector.telemetry)][0]

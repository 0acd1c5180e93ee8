"""The n profile's shared refits (hysid.profile.Memory): warm-started grid refits reach the objective of cold ones
with fewer runs, and a monitored block's next fit keeps the profile where the record did not move n's marginal."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from hysid import Building, Simulator
from hysid.estimate import Estimate
from hysid.identification import IdentificationResult, Options, identify
from hysid.laplace import Laplace
from hysid.loop import Fit
from hysid.problem import Problem, add_noise
from hysid.profile import REFIT_CHI2, Memory, conditional_prior, profile, remembering
from hysid.sensitivity import ResponseModel
from hysid.sequential import MonitorSettings, Observation, Posterior, update
from hysid.synthetic import kanai_tajimi

CHANNELS = [f"a[{i}]" for i in range(1, 6)]
#: the isolator's parameters and two stories' (the paper's fourteen profile alike, at three times the cost)
NAMES = ["k[1]", "k[2]", "c[1]", "alpha[1]", "beta[1]", "gamma[1]", "n[1]"]


@pytest.fixture(scope="module")
def observations() -> list[Observation]:
    """Four 4 s records of the paper's building, 5 % noise: the stacked fit of the first three profiles n."""
    truth, rng = Building.paper(), np.random.default_rng(200)
    out = []
    with Simulator(5, outputs=CHANNELS) as sim:
        for j in range(1, 5):
            rec = kanai_tajimi(4.0, 0.02, rng)
            run = sim.run(truth, rec)
            out.append(Observation(f"r{j}", rec, add_noise({c: run[c] for c in CHANNELS}, 0.05,
                                                           np.random.default_rng(2000 + j))))
    return out


def _laplace(res: IdentificationResult) -> Laplace:
    """The Gaussian posterior that hysid.profile.profile takes, from a result."""
    return Laplace(res.values, res.covariance, res.std, res.data_share, np.zeros(0), res.singular_values, res.cost,
                   float(np.sum(res.data_share)))


def test_warm_grid_refits_reach_the_cold_refits_objective_with_fewer_runs(observations):
    """Each grid value's refit against the profile before this change (the others from the estimate, the fit's own
    tolerance): the objective within REFIT_CHI2 (chi-square, so half of it in the objective) plus 0.05, never lower
    by more than that (the warm start finds the same conditional minimum), at fewer runs (0.77 of them when
    written); and none where the structure's initial prior is so much wider that the data determine n."""
    truth = Building.paper()
    obs = observations[:3]
    problem = Problem.create(truth, [o.record for o in obs], [o.measured for o in obs], NAMES, prior=0.3)
    opts = Options(workers=2, profile=(), continuation=0.0, restarts=0, screen=False)
    with Simulator(5, outputs=CHANNELS) as sim, ResponseModel.for_options(problem, opts, sim) as model:
        res = identify(problem, opts, model)
        j = NAMES.index("n[1]")
        before = model.simulations
        warm = profile(problem, _laplace(res), j, opts, model)
        warm_runs = model.simulations - before
        assert warm is not None and warm["runs"] == warm_runs
        others = [n for n in NAMES if n != "n[1]"]
        cold_opts = replace(opts, profile=(), progress=False)
        cold, before = [], model.simulations
        for v in warm["grid"]:
            if v == res.values[j]:
                cold.append(res.cost)
                continue
            building = problem.building.with_values(dict(res.parameters, **{"n[1]": v}))
            prior, own = conditional_prior(problem.prior, j, v)
            sub = Problem(building, problem.experiments, others, {n: problem.bounds[n] for n in others}, prior)
            fitter = Fit.for_problem(sub, cold_opts, model)
            start = np.array([res.parameters[n] for n in others]) / sub.scale
            cold.append(fitter.solve(np.clip(start, fitter.lo, fitter.hi)).point.objective + own)
        cold_runs = model.simulations - before
        # against an initial prior 1000 times wider than the Laplace std (a data share of 0.999), no profile runs
        determined = Memory(initial={"n[1]": 1000 * res.std[j] ** 2})
        with remembering(determined):
            assert profile(problem, _laplace(res), j, opts, model) is None
        assert model.simulations == before + cold_runs and determined.found["n[1]"]["outcome"] == "determined"
    gap = np.array(warm["objective"]) - np.array(cold)
    assert np.all(np.abs(gap) <= REFIT_CHI2 / 2 + 0.05), gap
    assert warm_runs < cold_runs, (warm_runs, cold_runs)


def test_a_block_keeps_its_profile_where_the_next_record_does_not_move_n(observations):
    """Records 1-3 (one block), then record 4 from the posterior as the service stores it (JSON): record 3's fit
    profiles n, record 4's keeps that profile (no run) and says so; profiled afresh, record 4's std of n is within
    5 % of the kept one, and the refits started from record 3's reach the same objective (within 0.1) at fewer runs
    than from none."""
    truth = Building.paper()
    settings = MonitorSettings(options=Options(workers=2))
    with Simulator(5, outputs=CHANNELS) as sim:
        posterior, ups = None, []
        for k, o in enumerate(observations[:3]):
            ups.append(update(truth, NAMES, settings, posterior, o, observations[:k], sim))
            posterior = ups[-1].posterior
        assert [u.profile["n[1]"]["ran"] for u in ups] == [False, False, True]
        assert ups[2].profile["n[1]"]["outcome"] == "profiled" and ups[2].profile["n[1]"]["runs"] > 0
        stored = Posterior.from_dict(json.loads(json.dumps(posterior.to_dict())))
        assert stored.profiles["n[1]"]["records"] == ["r1", "r2", "r3"]
        kept = update(truth, NAMES, settings, stored, observations[3], observations[:3], sim)
        assert kept.profile["n[1]"]["outcome"] == "reused" and kept.profile["n[1]"]["runs"] == 0
        # the published estimate says so too
        assert Estimate.from_update(kept).to_json()["profile"]["n[1]"]["outcome"] == "reused"
        assert kept.result.profiles["n[1]"]["reused"]["records"] == ["r1", "r2", "r3"]
        starts_only = Posterior.from_dict(stored.to_dict())
        starts_only.profiles = {n: {k: v for k, v in e.items() if k != "records"} for n, e in stored.profiles.items()}
        warm = update(truth, NAMES, settings, starts_only, observations[3], observations[:3], sim)
        none = Posterior.from_dict(stored.to_dict())
        none.profiles = {}
        cold = update(truth, NAMES, settings, none, observations[3], observations[:3], sim)
    j = NAMES.index("n[1]")
    assert warm.profile["n[1]"]["outcome"] == cold.profile["n[1]"]["outcome"] == "profiled"
    assert kept.result.std[j] == pytest.approx(cold.result.std[j], rel=0.05)
    assert np.allclose(warm.result.profiles["n[1]"]["objective"], cold.result.profiles["n[1]"]["objective"], atol=0.1)
    assert warm.profile["n[1]"]["runs"] < cold.profile["n[1]"]["runs"]
    assert kept.posterior.profiles["n[1]"]["records"] == ["r1", "r2", "r3"]  # the profile kept is record 3's


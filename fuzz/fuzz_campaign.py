"""Fuzz target: the campaign TOML loader of `sim_vehicle sweep`
(sim_vehicle/experiments/campaign.py ``load_campaign``, then ``expand``). Input: the file's
bytes. A bad file must raise ConfigError (file, key, reason) and nothing else; a file that
loads must expand into the design it states: rows numbered 0..n-1, n the product of the
listed factors' lengths times the samples of the ranges, every row's re-fly command naming
its scenario and its seed."""

import math
import shlex

import _harness

with _harness.instrumented(__name__):
    from sim_vehicle.experiments.campaign import expand, load_campaign

TARGET = "campaign"
MAX_ROWS = 4096     # larger designs load and are checked, but are not expanded on every input


def TestOneInput(data: bytes) -> None:
    camp = _harness.load_or_refuse("campaign.toml", data, load_campaign)
    if camp is None:
        return
    lists = [v for k, v in camp.factors.items() if isinstance(v, list)]
    has_range = any(isinstance(v, tuple) for v in camp.factors.values())
    n = math.prod(len(v) for v in lists) * (camp.samples if has_range else 1)
    assert n >= 1, camp
    if n > MAX_ROWS:
        return
    rows = expand(camp)
    assert [r["row"] for r in rows] == list(range(n)), (n, len(rows))
    for r in rows:
        words = shlex.split(r["command"])
        assert words[:3] == ["sim_vehicle", "fly", r["factors"]["scenario"]], words
        assert words[words.index("--seed") + 1] == str(r["flight_seed"]), words


if __name__ == "__main__":
    _harness.main(TestOneInput, TARGET)

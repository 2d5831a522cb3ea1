"""The batch engine's takeoff templates, computed all at once, against the fast engine's
scalar loop (model.step): the same state, bit for bit."""

import dataclasses
import random

from apfd.sim import batch, fast, model


def _bits(s: model.VehicleState) -> tuple:
    return tuple(x.hex() if isinstance(x, float) else x for x in dataclasses.astuple(s))


def test_vectorised_templates_are_the_scalar_loops_bit_for_bit(monkeypatch):
    rng = random.Random(5)
    alts = [10.0, 5.0, 0.5, 0.05, 25.0, 12.345, 60.0] + [round(rng.uniform(1.0, 35.0), 3) for _ in range(60)]
    params = [model.DEFAULT_PARAMS, dataclasses.replace(model.DEFAULT_PARAMS, vel_z_tc_s=0.7)]
    monkeypatch.setattr(fast, "TEMPLATES", {})
    want = {(a, p): fast._airborne_template(a, p) for a in alts for p in params}
    monkeypatch.setattr(fast, "TEMPLATES", {})
    batch._prefill_templates(set(want))
    assert set(fast.TEMPLATES) == set(want)  # every one computed at once (none left to the scalar loop)
    for key, s in want.items():
        assert _bits(fast.TEMPLATES[key]) == _bits(s), key
    assert {s.down_m for s in want.values()} != {want[(10.0, model.DEFAULT_PARAMS)].down_m}


def test_template_cache_is_bounded(monkeypatch):
    monkeypatch.setattr(fast, "TEMPLATES", {})
    monkeypatch.setattr(fast, "TEMPLATES_MAX", 3)
    for a in (5.0, 6.0, 7.0, 8.0):
        fast._airborne_template(a, model.DEFAULT_PARAMS)
    assert [a for a, _ in fast.TEMPLATES] == [6.0, 7.0, 8.0]  # the oldest left

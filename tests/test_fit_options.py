"""The BFGS fit's options as one object (fit/solve.py's FitOptions): validated once, the same fit either way.

A whole fit from a FitOptions runs in tests/test_fit_cli.py (the CLI builds one) and with
keywords in tests/test_fit.py; here, that both reach the model with the same options.
"""

import dataclasses

import numpy as np
import pytest

from atmos_warp.errors import OptionError
from atmos_warp.parameters import earth
from fit.samples import SkySamples
from fit.solve import FitOptions, fit_atmosphere


@pytest.mark.parametrize(
    "change,words",
    [
        ({"max_steps": 0}, "max_steps = 0 must be a whole number >= 1"),
        ({"coarse_max_steps": 2.5}, "coarse_max_steps = 2.5 must be a whole number >= 1"),
        ({"rtol": -1.0}, "rtol = -1.0 must be a finite number >= 0"),
        ({"atol": float("inf")}, "atol = inf must be a finite number >= 0"),
        ({"std_error_tables": "fine"}, "std_error_tables = 'fine'; valid values are 'coarse' and 'final'"),
        ({"chi2_tolerance": -0.1}, "chi2_tolerance = -0.1 must be a number >= 0"),
    ],
)
def test_bad_options_are_refused_when_built_in_one_line(change, words):
    with pytest.raises(OptionError) as error:
        FitOptions(**change)
    assert str(error.value) == words
    with pytest.raises(OptionError, match=words.split(" =")[0]):
        dataclasses.replace(FitOptions(), **change)


def tiny_samples():
    rng = np.random.default_rng(2)
    n = 30
    truth = earth().replace(mie_phase_g=0.75, mie_scale_height_m=1500.0)
    from atmos_warp.lookups import TableLookup
    from atmos_warp.precompute import precompute_tables

    view, azimuth, sun = rng.uniform(5, 85, n), rng.uniform(0, 180, n), np.full(n, 50.0)
    radiance, _ = TableLookup(precompute_tables(truth, "tiny")).sky_radiance(
        0.0, np.radians(view), np.radians(sun), np.radians(azimuth))
    return SkySamples(view, azimuth, sun, np.zeros(n), np.ones(n), radiance, ("L_680", "L_550", "L_440"), np.zeros(n, int))


class _Built(Exception):
    pass


def test_keywords_and_an_options_object_reach_the_model_alike(monkeypatch):
    built = []

    def record(self, *arguments, **keywords):
        built.append(self)
        raise _Built

    monkeypatch.setattr(FitOptions, "sky_model", record)
    samples = tiny_samples()
    options = FitOptions(relative=True, white_balance=True, sizes="tiny", orders=2, max_steps=7, prior="earth")
    for call in (lambda: fit_atmosphere(samples, earth(), ("mie_phase_g",), options),
                 lambda: fit_atmosphere(samples, earth(), ("mie_phase_g",), relative=True, white_balance=True, sizes="tiny",
                                        orders=2, max_steps=7, prior="earth"),
                 lambda: fit_atmosphere(samples, earth(), ("mie_phase_g",), options, max_steps=1)):
        with pytest.raises(_Built):
            call()
    assert built[0] == built[1] == options
    assert built[2] == dataclasses.replace(options, max_steps=1)


def test_options_are_given_whole_or_by_name():
    with pytest.raises(TypeError, match="options must be a FitOptions"):
        fit_atmosphere(None, earth(), ("mie_phase_g",), True)
    with pytest.raises(TypeError):
        fit_atmosphere(None, earth(), ("mie_phase_g",), no_such_option=1)

"""The parameter registry (atmos_warp/parameter_registry.py): one description per key, and every layer agrees with it.

The kernels index their packed parameter arrays by constants (kernels/precision.py), the
precompute fills those arrays, the JSON validates and writes the keys, the fit frees them and
the quantities map onto them; each of these is checked against the registry here, and a source
check keeps other modules from writing a list of keys of their own again.
"""

import ast
import dataclasses
import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import warp as wp

from atmos_warp import parameter_registry as registry
from atmos_warp.kernels.precision import (
    GROUND_ALBEDO,
    MIE_EXTINCTION,
    MIE_PHASE_G,
    MIE_SCALE_HEIGHT,
    MIE_SCATTERING,
    OZONE_ABSORPTION,
    OZONE_CENTER_ALTITUDE,
    OZONE_WIDTH,
    RAYLEIGH_SCALE_HEIGHT,
    RAYLEIGH_SCATTERING,
    SOLAR_IRRADIANCE,
)
from atmos_warp.parameters import AtmosphereParameters, earth

ROOT = Path(__file__).resolve().parents[1]


def test_the_registry_is_sound_and_its_slots_are_unique_and_contiguous():
    assert registry.registry_errors() == []
    assert sorted(registry.SPECTRAL_ROW_OF_KEY.values()) == list(range(registry.SPECTRAL_ROWS))
    assert sorted(registry.SCALAR_ENTRY_OF_KEY.values()) == list(range(registry.SCALAR_ENTRIES))
    packed = [*registry.SPECTRAL_ROW_OF_KEY, *registry.SCALAR_ENTRY_OF_KEY]
    assert sorted(packed) == sorted(registry.DIFFERENTIABLE_KEYS)
    assert set(registry.SPECTRAL_ROW_OF_KEY) <= set(registry.PER_WAVELENGTH_KEYS)
    assert not set(registry.SCALAR_ENTRY_OF_KEY) & set(registry.PER_WAVELENGTH_KEYS)


@pytest.mark.parametrize(
    "key,change,words",
    [
        ("ground_albedo", {"kernel_slot": registry.KernelSlot("spectral", 0)}, "spectral slots [0, 0, 1, 2, 3, 4]"),
        ("ground_albedo", {"kernel_slot": registry.KernelSlot("spectral", 7)}, "spectral slots"),
        ("mie_phase_g", {"kernel_slot": registry.KernelSlot("spectral", 6)}, "a spectral slot needs a per-wavelength key"),
        ("ozone_width_m", {"fit_transform": None}, "a fit transform is needed exactly for a differentiable key"),
        ("ozone_width_m", {"fit_transform": "sqrt"}, "is not one of"),
        ("mu_s_min", {"fit_transform": "log"}, "a fit transform is needed exactly for a differentiable key"),
        ("mie_scattering_per_m", {"at_most": "mie_phase_g"}, "is not another per-wavelength key"),
        ("ground_albedo", {"across_wavelengths": None}, "a rule across wavelengths is needed"),
        ("top_radius_m", {"kernel_slot": registry.KernelSlot("atmosphere", "bottom_radius")}, "an atmosphere field is named twice"),
        ("mie_phase_g", {"valid_range": registry.ValidRange(1.0, -1.0)}, "is empty"),
    ],
)
def test_a_broken_registry_is_named(key, change, words):
    broken = tuple(dataclasses.replace(e, **change) if e.key == key else e for e in registry.REGISTRY)
    errors = registry.registry_errors(broken)
    assert any(words in error for error in errors), errors
    doubled = registry.REGISTRY + (registry.REGISTRY[0],)
    assert "a key is listed twice" in registry.registry_errors(doubled)


def test_the_parameter_set_and_its_json_follow_the_registry(tmp_path):
    fields = tuple(field.name for field in dataclasses.fields(AtmosphereParameters))
    assert fields == registry.KEYS
    p = earth()
    data = json.loads(p.to_json())
    assert tuple(data) == registry.KEYS
    for e in registry.REGISTRY:
        assert isinstance(data[e.key], list) == e.per_wavelength
        assert all(e.valid_range.contains(v) for v in np.atleast_1d(data[e.key]))


#: The unit each key's name ends with (docs/conventions.md: SI units, the unit in every key).
UNIT_OF_SUFFIX = {"_w_m2_nm": "W m^-2 nm^-1", "_per_m": "m^-1", "_nm": "nm", "_rad": "rad", "_m": "m"}


def test_every_key_names_its_unit():
    for e in registry.REGISTRY:
        suffixes = [s for s in UNIT_OF_SUFFIX if e.key.endswith(s)]
        expected = UNIT_OF_SUFFIX[suffixes[0]] if suffixes else "1"  # no suffix: a pure number
        assert e.unit == expected, e.key


def test_valid_ranges_write_their_open_and_closed_ends():
    assert registry.entry("mie_phase_g").valid_range.text() == "(-1, 1)"
    assert registry.entry("rayleigh_scale_height_m").valid_range.text() == "[1, 1e+06]"
    assert registry.entry("mu_s_min").valid_range.text() == "[-1, 0)"
    valid = registry.entry("mu_s_min").valid_range
    assert valid.contains(-1.0) and not valid.contains(0.0) and not valid.contains(float("nan"))


# ----------------------------------------------------------------------------------------------
# The kernels read what the registry says


@wp.kernel
def read_every_slot(spectral: wp.array(dtype=wp.vec3), scalars: wp.array(dtype=wp.float32),
                    rows: wp.array(dtype=wp.vec3), entries: wp.array(dtype=wp.float32)):
    rows[0] = spectral[SOLAR_IRRADIANCE]
    rows[1] = spectral[RAYLEIGH_SCATTERING]
    rows[2] = spectral[MIE_SCATTERING]
    rows[3] = spectral[MIE_EXTINCTION]
    rows[4] = spectral[OZONE_ABSORPTION]
    rows[5] = spectral[GROUND_ALBEDO]
    entries[0] = scalars[RAYLEIGH_SCALE_HEIGHT]
    entries[1] = scalars[MIE_SCALE_HEIGHT]
    entries[2] = scalars[MIE_PHASE_G]
    entries[3] = scalars[OZONE_CENTER_ALTITUDE]
    entries[4] = scalars[OZONE_WIDTH]


#: What the kernels mean by each constant they index with, in the order `read_every_slot` copies them.
ROW_KEYS = ("solar_irradiance_w_m2_nm", "rayleigh_scattering_per_m", "mie_scattering_per_m", "mie_extinction_per_m",
            "ozone_absorption_per_m", "ground_albedo")
ENTRY_KEYS = ("rayleigh_scale_height_m", "mie_scale_height_m", "mie_phase_g", "ozone_center_altitude_m", "ozone_width_m")


def distinct_atmosphere() -> AtmosphereParameters:
    """Four wavelengths (two groups, the second padded) and a different value for every key and channel."""
    return earth((680.0, 550.0, 440.0, 400.0)).replace(
        solar_irradiance_w_m2_nm=[1.1, 1.2, 1.3, 1.4],
        rayleigh_scattering_per_m=[5e-6, 1.3e-5, 3.3e-5, 4.6e-5],
        mie_scattering_per_m=[3.1e-6, 3.2e-6, 3.3e-6, 3.4e-6],
        mie_extinction_per_m=[4.1e-6, 4.2e-6, 4.3e-6, 4.4e-6],
        ozone_absorption_per_m=[6e-7, 1.8e-6, 8e-8, 1e-8],
        ground_albedo=[0.11, 0.12, 0.13, 0.14],
        rayleigh_scale_height_m=8100.0, mie_scale_height_m=1300.0, mie_phase_g=0.71,
        ozone_center_altitude_m=24_000.0, ozone_width_m=29_000.0,
        sun_angular_radius_rad=0.0047, mu_s_min=-0.21,
    )


def test_a_kernel_reading_a_slot_gets_that_keys_value():
    from atmos_warp.precompute import AtmospherePrecomputation

    assert sorted(ROW_KEYS + ENTRY_KEYS) == sorted(registry.DIFFERENTIABLE_KEYS)
    p = distinct_atmosphere()
    pc = AtmospherePrecomputation(p, "tiny", orders=1)
    entries = wp.zeros(len(ENTRY_KEYS), dtype=wp.float32)
    for group in pc.groups:
        rows = wp.zeros(len(ROW_KEYS), dtype=wp.vec3)
        wp.launch(read_every_slot, dim=1, inputs=[group.spectral, pc.scalars, rows, entries])
        for key, row in zip(ROW_KEYS, rows.numpy()):
            np.testing.assert_allclose(row, p.array(key)[list(group.channels)], rtol=1e-6, err_msg=key)
    for key, value in zip(ENTRY_KEYS, entries.numpy()):
        assert value == pytest.approx(getattr(p, key), rel=1e-6), key
    for key, field_name in registry.ATMOSPHERE_FIELD_OF_KEY.items():
        assert getattr(pc.atmosphere, field_name) == pytest.approx(getattr(p, key), rel=1e-6), key
    assert len(pc.groups) == 2 and pc.groups[1].padded == (False, True, True)


# ----------------------------------------------------------------------------------------------
# Every key the tables differentiate can be freed in the BFGS fit


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def _logit(p):
    return np.log(p) - np.log1p(-p)


def expected_value(key: str, initial: AtmosphereParameters, shift: float, free_keys: set[str]) -> np.ndarray:
    """The registry's transform of `key`, written out (module text of atmos_warp/parameter_registry.py)."""
    e = registry.entry(key)
    v0 = initial.array(key)
    if e.fit_transform == "log":
        if e.key == "mie_extinction_per_m" and "mie_scattering_per_m" not in free_keys:
            s0 = initial.array("mie_scattering_per_m")
            return s0 + (v0 - s0) * math.exp(shift)  # with the scattering held, the absorption moves
        return v0 * math.exp(shift)
    if e.fit_transform == "logit":
        return _sigmoid(_logit(v0) + shift)
    if e.fit_transform == "tanh":
        return 0.99 * np.tanh(np.arctanh(v0 / 0.99) + shift)
    bound = initial.array(e.at_most)
    return _sigmoid(_logit(v0 / bound) + shift) * bound


FREE_NAMES = [name for key in registry.DIFFERENTIABLE_KEYS
              for name in ((key, f"{key}[*]") if registry.entry(key).per_wavelength else (key,))]


@pytest.mark.parametrize("name", FREE_NAMES)
def test_every_differentiable_key_can_be_freed_and_round_trips(name, tmp_path):
    from fit.model import ParameterTransform, parse_free_parameters

    initial = distinct_atmosphere()
    free = parse_free_parameters([name])
    key = free[0].key
    transform = ParameterTransform(initial, free)
    assert transform.size == (initial.n_wavelengths if name.endswith("[*]") else 1)
    assert set(transform.touched_keys) <= set(registry.DIFFERENTIABLE_KEYS) and key in transform.touched_keys
    start = transform.parameters(jnp.zeros(transform.size))
    for k in registry.KEYS:
        np.testing.assert_allclose(start.array(k), initial.array(k), rtol=1e-9, err_msg=k)
    moved = transform.parameters(jnp.full(transform.size, 0.1))
    np.testing.assert_allclose(moved.array(key), expected_value(key, initial, 0.1, {key}), rtol=1e-9)
    for k in set(registry.KEYS) - set(transform.touched_keys):
        assert moved.array(k).tolist() == initial.array(k).tolist(), k
    path = tmp_path / "fitted.json"
    moved.save(path)
    assert AtmosphereParameters.load(path) == moved
    assert transform.free_values(moved)[name] == pytest.approx(moved.array(key).tolist() if moved.array(key).ndim else float(moved.array(key)))


def test_the_whole_registry_can_be_freed_at_once_and_every_key_gets_a_gradient():
    """One forward and one backward pass through the Warp tape with every key free ('tiny' tables)."""
    import jax

    from fit.model import SkyModel
    from fit.samples import SkySamples

    p = distinct_atmosphere()
    rng = np.random.default_rng(1)
    n = 24
    view, azimuth, sun = rng.uniform(5, 85, n), rng.uniform(0, 180, n), rng.choice([30.0, 70.0], n)
    values = rng.uniform(0.5, 1.5, (n, p.n_wavelengths))
    samples = SkySamples(view, azimuth, sun, np.zeros(n), np.ones(n), values,
                         tuple(f"L_{w:g}" for w in p.wavelengths_nm), np.zeros(n, int))
    every = [f"{key}[*]" if registry.entry(key).per_wavelength else key for key in registry.DIFFERENTIABLE_KEYS]
    model = SkyModel(samples, p, every, relative=True, sizes="tiny", orders=2)
    assert model.transform.touched_keys == registry.DIFFERENTIABLE_KEYS
    loss, gradient = jax.value_and_grad(model.loss)(jnp.zeros(model.transform.size))
    gradient = np.asarray(gradient)
    assert np.isfinite(float(loss)) and gradient.shape == (model.transform.size,)
    assert np.all(np.isfinite(gradient))
    # every free value moves the loss (the solar irradiance only through the exposure: per channel it cancels)
    moving = [slot for slot in model.transform.slots if slot.parameter.key != "solar_irradiance_w_m2_nm"]
    for slot in moving:
        assert np.any(gradient[slot.start : slot.start + slot.size] != 0), slot.parameter.name


# ----------------------------------------------------------------------------------------------
# The quantities map onto the registry


def test_the_fit_quantities_map_only_onto_registry_keys(monkeypatch):
    from fit import quantities

    assert quantities._quantity_map_errors() == []
    qmap = quantities.QuantityMap(earth(), tuple(quantities.QUANTITIES))
    produced = qmap.kernel_values({})
    assert set(produced) == set(qmap.touched_keys) and set(produced) <= set(registry.DIFFERENTIABLE_KEYS)
    for key, value in produced.items():
        assert np.shape(value) == ((3,) if registry.entry(key).per_wavelength else ()), key
    monkeypatch.setitem(quantities.KEYS_OF_QUANTITY, "ozone_column_du", ("ozone_column_per_m",))
    assert quantities._quantity_map_errors() == ["ozone_column_du maps onto ozone_column_per_m, not a differentiable key"]


# ----------------------------------------------------------------------------------------------
# No other module writes a key list


#: Collections of keys that are choices, not descriptions of the parameter set (adding a key
#: never needs them changed), each with where it is and why it stays.
ALLOWED_KEY_LISTS = {
    ("fit/model.py", "DEFAULT_FREE"): "the BFGS fit's default free set: a choice of the fit",
    ("fit/plausibility.py", "PRIOR_SCALES"): "the 'earth' prior of the BFGS fit: which keys it holds, and how hard",
    ("fit/plausibility.py", "plausibility"): "the report's choice of what to judge against Earth's ranges (the prior's keys, "
                                             "and the keys behind the derived aerosol optical depth)",
    ("fit/quantities.py", "KEYS_OF_QUANTITY"): "the keys each quantity changes: the quantities' map (checked against the registry at import)",
    ("atmos_warp/tables.py", "_EXTINCTION_KEYS"): "the physics of one bound: the coefficients that make up the extinction",
}


def key_lists(path: Path) -> list[tuple[int, str, list[str]]]:
    """(line, enclosing name, keys) of each tuple, list, set or dict literal made of 3 or more registry keys only.

    ``key[*]`` counts as its key. A collection that also holds other strings (quantity names,
    derived quantities) is a list of something else.
    """
    keys = set(registry.KEYS)
    found = []

    def visit(node, owner):
        for child in ast.iter_child_nodes(node):
            name = owner
            if isinstance(child, (ast.FunctionDef, ast.ClassDef)):
                name = child.name
            elif isinstance(child, (ast.Assign, ast.AnnAssign)):
                targets = child.targets if isinstance(child, ast.Assign) else [child.target]
                name = next((t.id for t in targets if isinstance(t, ast.Name)), owner)
            elts = None
            if isinstance(child, (ast.Tuple, ast.List, ast.Set)):
                elts = child.elts
            elif isinstance(child, ast.Dict):
                elts = [k for k in child.keys if k is not None]
            if elts:
                strings = [e.value.removesuffix("[*]") for e in elts if isinstance(e, ast.Constant) and isinstance(e.value, str)]
                if len(strings) >= 3 and len(strings) == len(elts) and all(s in keys for s in strings):
                    found.append((child.lineno, name, strings))
            visit(child, name)

    visit(ast.parse(path.read_text()), "<module>")
    return found


def test_no_module_but_the_registry_spells_a_list_of_keys():
    offending = []
    for package in ("atmos_warp", "fit", "render", "app", "benchmarks", "examples"):
        for path in sorted((ROOT / package).rglob("*.py")):
            relative = str(path.relative_to(ROOT))
            if relative == "atmos_warp/parameter_registry.py":
                continue
            for line, owner, keys in key_lists(path):
                if (relative, owner) not in ALLOWED_KEY_LISTS:
                    offending.append(f"{relative}:{line} ({owner}): {keys}")
    assert not offending, "derive these from atmos_warp.parameter_registry: " + "; ".join(offending)


def test_the_key_list_check_sees_a_list_of_keys(tmp_path):
    module = tmp_path / "bad.py"
    module.write_text('ROWS = {"ground_albedo": 0, "mie_phase_g": 1, "ozone_width_m[*]": 2}\n'
                      'QUANTITIES = ("mie_phase_g", "ground_albedo", "aerosol_optical_depth_550nm")\n')
    assert key_lists(module) == [(1, "ROWS", ["ground_albedo", "mie_phase_g", "ozone_width_m"])]


def test_the_conventions_page_shows_the_registry():
    page = (ROOT / "docs" / "conventions.md").read_text()
    assert registry.registry_table_markdown() in page

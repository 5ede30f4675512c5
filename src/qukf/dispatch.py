"""Models and sensors bound to compiled code by the *type* of their parameters.

The filter cores know nothing of a model but a few functions, and the simulator knows nothing
of a sensor but how it measures the truth. Here those functions are looked up from the type of
the data they are given, so that one compiled filter step (or one simulation kernel) serves
every model and every sensor set, is cached on disk by numba like any kernel (a step that took
the functions as arguments could not be: see :func:`qukf._jit.jit_uncached`), and costs nothing
at run time: the lookup happens when numba compiles the step for those types.

* A **model** is a numpy structured dtype, its parameters, registered (:func:`register_model`)
  with

  - ``f(x, u, p, out)``: the state after one step, into ``out`` (nx,);
  - ``F(x, u, p, out)``: its error-state Jacobian ``d (f(x ⊕ dx) ⊖ f(x)) / d dx`` (n, n);
  - ``physical(x, p_arr, out)``: the physical state (:data:`qukf.layout.PHYSICAL`, 19) of a
    model state, ``p_arr`` the one-element record array (optional: what a compiled loop that
    records the estimate needs);
  - ``tail(x, u, p, out)`` with ``tail_from`` (optional): the model's *linear tail*, the
    error-state directions from ``tail_from`` on, along which its step is affine with the rest
    of the state held, ``f(x ⊕ e) ⊖ f(x) = J e`` exactly for ``e`` in the tail, with ``J`` free
    of the tail and zero on the quaternion blocks. ``tail`` writes ``J`` transposed for the
    last ``k`` directions, ``k = out.shape[0]`` (at most ``n - tail_from``), into ``out``
    (k, n): row ``j`` the image of direction ``n - k + j``. A UKF then predicts those
    directions in closed form (:func:`qukf.filters.ukf_core.ukf_predict_end`);

  ``p`` is one record of that dtype: the parameters of one step, its length among them.
* A **sensor unit** is a structured dtype (the offsets of the blocks it reads, its constants),
  registered (:func:`register_sensor`) with its sizes (``ny`` numbers in its measurement,
  ``m`` in its residual, ``noise`` standard-normal draws per simulated sample) and

  - ``h(x, u, p, s, out, o)``: its predicted measurement into ``out[o : o + ny]``;
  - ``H(x, u, p, s, out, r)``: its rows ``r : r + m`` of the (my, n) error-state Jacobian,
    which are zero on entry (the set zeroes the whole Jacobian once): it writes the nonzeros;
  - ``simulate(x_true, noise, s, out, o, k)``: a measurement of the physical truth
    (:data:`qukf.layout.PHYSICAL`, plus what the unit reads beyond it) into ``out[o : o + ny]``,
    from the scaled noise draws ``noise[k : k + noise]``;
  - ``tail_affine``: True when ``h`` is affine in every block of a model's linear tail (see
    ``tail`` above) with the other blocks held, so that ``H``'s tail columns are exact (a UKF
    then updates those directions in closed form,
    :func:`qukf.filters.ukf_core.update_tail_rows_into`);

  ``s`` is one record of the unit's dtype and ``p`` the model's (a unit may need the input or
  the model's constants: an accelerometer does).
* A **sensor set** is a structured dtype whose fields are unit records, in measurement order
  (:func:`sensor_set_dtype`): its measurement is the units' measurements one after the other.

A record is handed to a compiled function as a one-element structured array: numba types it
almost as fast as a plain array, where a tuple or a named tuple costs about a microsecond per
call. Each registry is keyed by the dtype's field names, so two models (or units) must differ
in them.

The entry points (:func:`process`, :func:`process_jacobian`, :func:`physical_state`, :func:`measure`,
:func:`measure_jacobian`, :func:`simulate`) are plain Python functions that look the functions
up at run time, the path that runs under ``NUMBA_DISABLE_JIT=1``, and numba ``overload``\\ s that
resolve them when a caller is compiled: the same registered functions either way. A sensor
set's loop over its units is generated as straight-line code for each set type.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numba.core import types
from numba.extending import overload
from numba.np.numpy_support import as_dtype

Fn = Callable[..., Any]


@dataclass(frozen=True)
class ModelFunctions:
    """The compiled functions of one registered model."""

    name: str
    f: Fn
    F: Fn | None
    physical: Fn | None = None
    tail: Fn | None = None
    tail_from: int = -1  # the error offset where the linear tail begins (-1: no tail)


@dataclass(frozen=True)
class SensorFunctions:
    """The compiled functions and sizes of one registered sensor unit."""

    name: str
    ny: int
    m: int
    noise: int
    h: Fn
    H: Fn | None
    simulate: Fn | None
    tail_affine: bool = False


_MODELS: dict[tuple[str, ...], ModelFunctions] = {}
_SENSORS: dict[tuple[str, ...], SensorFunctions] = {}


def _key(dtype: np.dtype[Any]) -> tuple[str, ...]:
    names = dtype.names
    if not names:
        raise TypeError(f"a model or a sensor is a structured dtype with named fields, got {dtype}")
    return tuple(names)


def register_model(name: str, dtype: np.dtype[Any], f: Fn, F: Fn | None = None, physical: Fn | None = None,
                   tail: Fn | None = None, tail_from: int = -1) -> None:
    """Bind the process model ``f`` (its Jacobian ``F``, for the EKF, its map to the physical
    state ``physical``, and the transition ``tail`` of its linear tail from the error offset
    ``tail_from`` on: see the module docstring) to the parameter dtype."""
    key = _key(dtype)
    old = _MODELS.get(key)
    if old is not None and old.name != name:
        raise ValueError(f"model {name!r}: its parameter fields {key} are those of model {old.name!r}")
    if (tail is None) != (tail_from < 0):
        raise ValueError(f"model {name!r}: a linear tail needs both its transition and where it begins")
    _MODELS[key] = ModelFunctions(name, f, F, physical, tail, tail_from)


def tail_size(dtype: np.dtype[Any], n: int) -> int:
    """The directions of the linear tail of the model whose parameters have ``dtype``, in an
    error state of ``n`` directions (its registered ``tail_from`` on; 0 without a tail)."""
    fns = model_functions(dtype)
    return max(n - fns.tail_from, 0) if fns.tail is not None else 0


def register_sensor(name: str, dtype: np.dtype[Any], ny: int, m: int, noise: int, h: Fn, H: Fn | None = None,
                    simulate: Fn | None = None, tail_affine: bool = False) -> None:
    """Bind a sensor unit's functions and sizes to its record dtype (see the module docstring)."""
    key = _key(dtype)
    old = _SENSORS.get(key)
    if old is not None and old.name != name:
        raise ValueError(f"sensor {name!r}: its fields {key} are those of sensor {old.name!r}")
    if tail_affine and H is None:
        raise ValueError(f"sensor {name!r}: affine in a linear tail, it needs its Jacobian")
    _SENSORS[key] = SensorFunctions(name, ny, m, noise, h, H, simulate, tail_affine)


def model_functions(dtype: np.dtype[Any]) -> ModelFunctions:
    """The registered functions of the model whose parameters have ``dtype``."""
    try:
        return _MODELS[_key(dtype)]
    except KeyError:
        raise TypeError(f"no model is registered for parameters with fields {dtype.names}") from None


def sensor_functions(dtype: np.dtype[Any]) -> SensorFunctions:
    """The registered functions of the sensor unit whose records have ``dtype``."""
    try:
        return _SENSORS[_key(dtype)]
    except KeyError:
        raise TypeError(f"no sensor is registered for records with fields {dtype.names}") from None


def sensor_set_dtype(units: Sequence[tuple[str, np.dtype[Any]]]) -> np.dtype[Any]:
    """The dtype of a sensor set: one field per ``(name, unit dtype)``, in measurement order."""
    return np.dtype([(name, dt) for name, dt in units])


def record(dtype: np.dtype[Any], **values: Any) -> np.ndarray:
    """A one-element structured array of ``dtype`` with the fields ``values`` (the rest zero):
    the form in which compiled functions take a record (see :func:`argument`)."""
    a = np.zeros(1, dtype=dtype)
    for k, v in values.items():
        a[0][k] = v
    return a


def argument(rec: np.ndarray) -> np.ndarray:
    """The record array ``rec`` as the compiled functions should be handed it.

    Compiled, the plain structured array: numba types it in about 0.3 µs per call, where a
    ``numpy.recarray`` costs 2.3 µs (its type is looked up the slow way). Under
    ``NUMBA_DISABLE_JIT=1``, a ``recarray`` view of the same memory: its records have the
    attribute access (``p.mass_kg``) that the functions, run as plain Python, use.
    """
    return rec.view(np.recarray) if numba.config.DISABLE_JIT else rec  # type: ignore[attr-defined]


def _numpy_dtype(t: Any) -> np.dtype[Any]:
    """The numpy dtype of a numba record type (or of the records of a record array type)."""
    return as_dtype(t.dtype if isinstance(t, types.Array) else t)


def _required(fn: Fn | None, what: str) -> Fn:
    if fn is None:
        raise TypeError(f"{what} is not registered")
    return fn


def _units(s_dtype: np.dtype[Any]) -> list[tuple[str, SensorFunctions]]:
    """The fields of a sensor set's dtype with their units' registered functions."""
    return [(name, sensor_functions(s_dtype.fields[name][0])) for name in s_dtype.names or ()]  # type: ignore[index]


# --- the entry points: plain Python (run-time lookup) ------------------------------------------


def process(x: np.ndarray, u: np.ndarray, p: Any, out: np.ndarray) -> None:
    """``out = f(x, u)`` of the model whose parameters ``p`` (a record) are."""
    model_functions(p.dtype).f(x, u, p, out)


def process_jacobian(x: np.ndarray, u: np.ndarray, p: Any, out: np.ndarray) -> None:
    """``out = F(x, u)`` (n, n), the error-state Jacobian of the model of ``p``."""
    fns = model_functions(p.dtype)
    _required(fns.F, f"the Jacobian of model {fns.name!r}")(x, u, p, out)


def process_tail(x: np.ndarray, u: np.ndarray, p: Any, out: np.ndarray) -> None:
    """``out`` (k, n) = the transition of the last ``k`` directions of the linear tail of the
    model of ``p``, transposed (see the module docstring)."""
    fns = model_functions(p.dtype)
    _required(fns.tail, f"the linear tail of model {fns.name!r}")(x, u, p, out)


def physical_state(x: np.ndarray, p_arr: np.ndarray, out: np.ndarray) -> None:
    """``out`` (19,) = the physical state of the model state ``x`` of the model of ``p_arr``
    (its one-element record array)."""
    fns = model_functions(p_arr.dtype)
    _required(fns.physical, f"the physical state of model {fns.name!r}")(x, p_arr, out)


def measure(x: np.ndarray, u: np.ndarray, p: Any, s: Any, out: np.ndarray) -> None:
    """The sensor set ``s`` (a record of unit records): each unit's ``h`` one after the other
    into ``out`` (ny,)."""
    o = 0
    for name, fns in _units(s.dtype):
        fns.h(x, u, p, s[name], out, o)
        o += fns.ny


def measure_jacobian(x: np.ndarray, u: np.ndarray, p: Any, s: Any, out: np.ndarray) -> None:
    """The error-state Jacobian (my, n) of the sensor set ``s``: zeroed, then unit by unit."""
    out[:, :] = 0.0
    r = 0
    for name, fns in _units(s.dtype):
        _required(fns.H, f"the Jacobian of sensor {fns.name!r}")(x, u, p, s[name], out, r)
        r += fns.m


def set_is_tail_affine(s_dtype: np.dtype[Any]) -> bool:
    """Whether every unit of the sensor set of ``s_dtype`` is affine in a linear tail."""
    return all(fns.tail_affine for _, fns in _units(s_dtype))


def measure_tail_jacobian(x: np.ndarray, u: np.ndarray, p: Any, s: Any, out: np.ndarray) -> None:
    """:func:`measure_jacobian`, for a set whose every unit is affine in a linear tail
    (:func:`set_is_tail_affine`): only its tail columns are used; for another set, nothing."""
    if set_is_tail_affine(s.dtype):
        measure_jacobian(x, u, p, s, out)


def simulate(x_true: np.ndarray, noise: np.ndarray, s: Any, out: np.ndarray) -> None:
    """A measurement (ny,) of the truth ``x_true`` by the sensor set ``s``, each unit taking
    its share of the scaled noise draws ``noise`` (in order) into ``out``."""
    o = k = 0
    for name, fns in _units(s.dtype):
        _required(fns.simulate, f"the simulation of sensor {fns.name!r}")(x_true, noise, s[name], out, o, k)
        o += fns.ny
        k += fns.noise


# --- their compiled overloads ----------------------------------------------------------------
# numba checks that an overload's parameters equal its implementation's, annotations included:
# these typing functions are left unannotated.


@overload(process, inline="always")
def _process_overload(x, u, p, out):  # type: ignore[no-untyped-def]
    f = model_functions(_numpy_dtype(p)).f

    def impl(x, u, p, out):  # type: ignore[no-untyped-def]
        f(x, u, p, out)

    return impl


@overload(process_jacobian, inline="always")
def _process_jacobian_overload(x, u, p, out):  # type: ignore[no-untyped-def]
    fns = model_functions(_numpy_dtype(p))
    F = _required(fns.F, f"the Jacobian of model {fns.name!r}")

    def impl(x, u, p, out):  # type: ignore[no-untyped-def]
        F(x, u, p, out)

    return impl


@overload(process_tail, inline="always")
def _process_tail_overload(x, u, p, out):  # type: ignore[no-untyped-def]
    tail = model_functions(_numpy_dtype(p)).tail
    if tail is None:
        # A model without a tail: the steps that call this under ``n_lin > 0`` are compiled
        # for it too, and never reach it (its filters have n_lin = 0).
        def none(x, u, p, out):  # type: ignore[no-untyped-def]
            pass

        return none

    def impl(x, u, p, out):  # type: ignore[no-untyped-def]
        tail(x, u, p, out)

    return impl


@overload(physical_state, inline="always")
def _physical_state_overload(x, p_arr, out):  # type: ignore[no-untyped-def]
    fns = model_functions(_numpy_dtype(p_arr))
    phys = _required(fns.physical, f"the physical state of model {fns.name!r}")

    def impl(x, p_arr, out):  # type: ignore[no-untyped-def]
        phys(x, p_arr, out)

    return impl


def _unrolled(signature: str, call: str, fn_of: Callable[[SensorFunctions], Fn], step: Callable[[SensorFunctions],
              tuple[int, int]], s: Any, zero_out: bool = False) -> Fn:
    """A sensor set's loop over its units written out as straight-line code for the set type
    ``s``: one call per unit, bound to that unit's registered function, with its record (the
    field of ``s``) and the running offsets ``o`` and ``k`` advanced by the unit's sizes
    (``step``); ``zero_out``: zero the (2-D) output first, once."""
    namespace: dict[str, Any] = {}
    lines = [f"def impl({signature}):", "    o = 0", "    k = 0"]
    if zero_out:
        lines.append("    out[:, :] = 0.0")
    for j, (name, fns) in enumerate(_units(_numpy_dtype(s))):
        namespace[f"unit{j}"] = fn_of(fns)
        lines.append(f"    unit{j}({call.format(field=f's.{name}')})")
        do, dk = step(fns)
        lines.append(f"    o += {do}")
        lines.append(f"    k += {dk}")
    exec("\n".join(lines), namespace)
    return namespace["impl"]  # type: ignore[no-any-return]


@overload(measure, inline="always")
def _measure_overload(x, u, p, s, out):  # type: ignore[no-untyped-def]
    return _unrolled("x, u, p, s, out", "x, u, p, {field}, out, o", lambda f: f.h, lambda f: (f.ny, 0), s)


@overload(measure_jacobian, inline="always")
def _measure_jacobian_overload(x, u, p, s, out):  # type: ignore[no-untyped-def]
    return _unrolled("x, u, p, s, out", "x, u, p, {field}, out, o",
                     lambda f: _required(f.H, f"the Jacobian of sensor {f.name!r}"), lambda f: (f.m, 0), s,
                     zero_out=True)


@overload(measure_tail_jacobian, inline="always")
def _measure_tail_jacobian_overload(x, u, p, s, out):  # type: ignore[no-untyped-def]
    if not set_is_tail_affine(_numpy_dtype(s)):
        # Its filters update with every sigma point (n_lin = 0) and never reach this.
        def none(x, u, p, s, out):  # type: ignore[no-untyped-def]
            pass

        return none
    return _measure_jacobian_overload(x, u, p, s, out)


@overload(simulate, inline="always")
def _simulate_overload(x_true, noise, s, out):  # type: ignore[no-untyped-def]
    return _unrolled("x_true, noise, s, out", "x_true, noise, {field}, out, o, k",
                     lambda f: _required(f.simulate, f"the simulation of sensor {f.name!r}"),
                     lambda f: (f.ny, f.noise), s)

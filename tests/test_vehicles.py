"""Vehicle files: the schema and its one-line errors, the rank and hover checks, the presets,
the effectiveness of known rotors, the sub-vehicle allocation, and ``qukf vehicles``."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from qukf.cli import main
from qukf.configio import ConfigError
from qukf.vehicles import (
    allocation,
    describe,
    hover_thrusts_n,
    load_vehicle,
    preset,
    preset_names,
    resolve_vehicle,
    vehicle_from_mapping,
)
from qukf.vehicles.model import authority_warnings

EXIT_BAD_INPUT = 2
EXACT_TOL = 1e-12
G = 9.81

HEXA_TOML = """\
name = "test-hexa"
mass_kg = 2.4
inertia_kg_m2 = [[0.035, 0.0, 0.0], [0.0, 0.035, 0.0], [0.0, 0.0, 0.062]]
"""


def hexa_rotor_tables(arm_m: float = 0.25, c_m: float = 0.016, t_max: float = 10.0) -> str:
    """Six rotors at 60 degrees on a circle, alternating spins."""
    out = []
    for i in range(6):
        a = np.pi / 3 * i
        out.append(f"[[rotor]]\nposition_m = [{float(arm_m * np.cos(a))!r}, {float(arm_m * np.sin(a))!r}, 0.0]\n"
                   f"axis = [0.0, 0.0, 1.0]\nspin = {1 if i % 2 == 0 else -1}\ntorque_per_thrust_m = {c_m}\n"
                   f"thrust_min_n = 0.0\nthrust_max_n = {t_max}\n")
    return "\n".join(out)


def _write(tmp_path: Path, text: str, name: str = "v.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _rotor(**over: object) -> dict[str, object]:
    r: dict[str, object] = {"position_m": [0.2, 0.0, 0.0], "axis": [0.0, 0.0, 1.0], "spin": 1,
                            "torque_per_thrust_m": 0.01, "thrust_min_n": 0.0, "thrust_max_n": 5.0}
    r.update(over)
    return r


def _quad(**over: object) -> dict[str, object]:
    """A 1 kg quad-plus as a mapping; ``over`` replaces top-level keys."""
    rotors = [_rotor(position_m=p, spin=s) for p, s in
              (([0.2, 0.0, 0.0], 1), ([0.0, 0.2, 0.0], -1), ([-0.2, 0.0, 0.0], 1), ([0.0, -0.2, 0.0], -1))]
    data: dict[str, object] = {"name": "quad", "mass_kg": 1.0,
                               "inertia_kg_m2": [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.02]],
                               "rotor": rotors}
    data.update(over)
    return data


def test_the_presets_load() -> None:
    assert preset_names() == ("acsl-x8", "jmavsim-quad", "transport")
    t = preset("transport")
    assert t.mass_kg == 3.49 and t.n_rotors == 8 and t.has_sub_vehicles
    np.testing.assert_array_equal(t.inertia, np.diag([3.227, 0.061, 3.277]))
    np.testing.assert_array_equal(t.thrust_max_n, 8.75)
    x8 = preset("acsl-x8")
    assert x8.mass_kg == 1.920 and x8.n_rotors == 8 and not x8.has_sub_vehicles
    np.testing.assert_array_equal(x8.thrust_min_n, 0.3)
    np.testing.assert_array_equal(x8.thrust_max_n, 9.5)
    j = preset("jmavsim-quad")
    assert j.mass_kg == 0.8 and j.n_rotors == 4
    np.testing.assert_array_equal(j.inertia, np.diag([0.005, 0.005, 0.009]))


def test_acsl_x8_is_the_flight_stacks_vehicle_in_flu() -> None:
    v = preset("acsl-x8")
    J_frd = np.array([[2.271990e-02, -6.557000e-06, -1.003498e-03], [-6.557000e-06, 2.202047e-02, 5.658400e-06],
                      [-1.003498e-03, 5.658400e-06, 1.614693e-02]])
    S = np.diag([1.0, -1.0, -1.0])
    np.testing.assert_array_equal(v.inertia, S @ J_frd @ S)
    lx, ly = 0.0881269, 0.1083450
    # motor i: (x, y) sign in FRD and yaw sign about FRD z (the mixer of vehicle_info.hpp)
    frd = [(1, 1, 1), (1, -1, -1), (-1, -1, 1), (-1, 1, -1), (1, -1, 1), (1, 1, -1), (-1, 1, 1), (-1, -1, -1)]
    E = v.effectiveness()
    for i, (sx, sy, yaw) in enumerate(frd):
        p_frd = np.array([sx * lx, sy * ly, 0.0])
        # in FRD the thrust is along -z and the yaw torque per newton is yaw * 0.01 about FRD z
        m_frd = np.cross(p_frd, [0.0, 0.0, -1.0]) + np.array([0.0, 0.0, yaw * 0.01])
        np.testing.assert_allclose(E[3:, i], S @ m_frd, atol=EXACT_TOL)  # FRD -> FLU
        np.testing.assert_array_equal(E[:3, i], [0.0, 0.0, 1.0])


def test_jmavsim_rotors_are_the_simulators() -> None:
    v = preset("jmavsim-quad")
    E = v.effectiveness()
    a = 0.165 / np.sqrt(2.0)
    # rotor 0 front-right, 1 rear-left, 2 front-left, 3 rear-right (FRD: y right)
    frd_xy = [(a, a), (-a, -a), (a, -a), (-a, a)]
    yaw_frd = [0.05, 0.05, -0.05, -0.05]  # N m per unit command, 4.0 N per unit command
    for i, ((x, y), yaw) in enumerate(zip(frd_xy, yaw_frd, strict=True)):
        np.testing.assert_allclose(v.rotor[i].position_m[:2], [x, -y], atol=EXACT_TOL)
        assert E[5, i] == pytest.approx(-yaw / 4.0, abs=EXACT_TOL)


def test_effectiveness_of_a_known_tilted_rotor() -> None:
    # A rotor at p = [0.3, -0.1, 0.05] m tilted 30 deg about body x, reaction torque -0.02 m.
    s, c = np.sin(np.pi / 6), np.cos(np.pi / 6)
    r = _rotor(position_m=[0.3, -0.1, 0.05], axis=[0.0, -s, c], spin=-1, torque_per_thrust_m=0.02)
    data = _quad()
    data["rotor"] = [*data["rotor"], r]  # type: ignore[misc]
    v = vehicle_from_mapping(data)
    col = v.effectiveness()[:, 4]
    a = np.array([0.0, -s, c])
    # p x a by hand: [p_y a_z - p_z a_y, p_z a_x - p_x a_z, p_x a_y - p_y a_x]
    pxa = np.array([-0.1 * c - 0.05 * -s, 0.05 * 0.0 - 0.3 * c, 0.3 * -s - (-0.1) * 0.0])
    np.testing.assert_allclose(col, np.r_[a, pxa - 0.02 * a], atol=EXACT_TOL)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"mass_kg": -1.0}, r"^mass_kg: must be finite and > 0"),
        ({"mass_kg": 0.0}, r"^mass_kg: must be finite and > 0"),
        ({"inertia_kg_m2": [[0.01, 0.001, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.02]]},
         r"^inertia_kg_m2: must be symmetric"),
        ({"inertia_kg_m2": [[0.01, 0.0, 0.0], [0.0, -0.01, 0.0], [0.0, 0.0, 0.02]]},
         r"^inertia_kg_m2: must be positive definite"),
        ({"inertia_kg_m2": [[0.01, 0.0], [0.0, 0.01]]}, r"^inertia_kg_m2: must have 3 elements"),
        ({"drag_n_per_m_s": [0.1, -0.1, 0.0]}, r"^drag_n_per_m_s\[1\]: must be finite and >= 0"),
        ({"masss_kg": 1.0}, r"^masss_kg: unknown key"),
        ({"name": ""}, r"^name: must be a non-empty string"),
        ({"control": 3}, r"^control: must be a table"),
        ({"rotor": []}, r"^rotor: no rotors"),
    ],
)
def test_vehicle_errors_name_the_field(change: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        vehicle_from_mapping(_quad(**change))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"axis": [0.0, 0.1, 1.0]}, r"^rotor\[2\]\.axis: must be a unit vector"),
        ({"axis": [0.0, 0.0, 2.0]}, r"^rotor\[2\]\.axis: must be a unit vector"),
        ({"spin": 0}, r"^rotor\[2\]\.spin: must be \+1 or -1"),
        ({"spin": 1.0}, r"^rotor\[2\]\.spin: must be an integer"),
        ({"thrust_min_n": 6.0}, r"^rotor\[2\]\.thrust_min_n: 6 N is above thrust_max_n = 5 N"),
        ({"thrust_min_n": -1.0}, r"^rotor\[2\]\.thrust_min_n: must be finite and >= 0"),
        ({"thrust_max_n": 0.0}, r"^rotor\[2\]\.thrust_max_n: must be finite and > 0"),
        ({"torque_per_thrust_m": -0.01}, r"^rotor\[2\]\.torque_per_thrust_m: must be finite and >= 0"),
        ({"position_m": [0.0, 0.0]}, r"^rotor\[2\]\.position_m: must have 3 elements"),
        ({"spinn": 1}, r"^rotor\[2\]\.spinn: unknown key"),
        ({"uav": "one"}, r"^rotor\[2\]\.uav: must be an integer"),
    ],
)
def test_rotor_errors_name_the_rotor_and_the_field(change: dict[str, object], message: str) -> None:
    data = _quad()
    rotors = list(data["rotor"])  # type: ignore[call-overload]
    rotors[2] = {**rotors[2], **change}
    with pytest.raises(ConfigError, match=message):
        vehicle_from_mapping({**data, "rotor": rotors})


def test_missing_keys_are_named() -> None:
    data = _quad()
    del data["mass_kg"]
    with pytest.raises(ConfigError, match=r"^mass_kg: missing"):
        vehicle_from_mapping(data)
    data = _quad()
    rotors = list(data["rotor"])  # type: ignore[call-overload]
    rotors[1] = {k: v for k, v in rotors[1].items() if k != "thrust_max_n"}
    with pytest.raises(ConfigError, match=r"^rotor\[1\]\.thrust_max_n: missing"):
        vehicle_from_mapping({**data, "rotor": rotors})


def test_rank_check_refuses_rotors_without_yaw_or_roll_authority() -> None:
    data = _quad()
    no_yaw = [{**r, "spin": 1} for r in data["rotor"]]  # type: ignore[attr-defined]
    with pytest.raises(ConfigError, match=r"^rotor: the 4 rotors cannot produce total thrust and all three "
                       r"torques: .* rank 3 < 4 \(-0\.01 Fz \+ Mz is zero whatever the rotor thrusts\)"):
        vehicle_from_mapping({**data, "rotor": no_yaw})
    # all four on the x axis: no roll moment
    on_x = [_rotor(position_m=[x, 0.0, 0.0], spin=s) for x, s in ((0.2, 1), (0.1, -1), (-0.1, 1), (-0.2, -1))]
    with pytest.raises(ConfigError, match=r"^rotor: .*rank 3 < 4 \(Mx is zero whatever"):
        vehicle_from_mapping({**data, "rotor": on_x})
    with pytest.raises(ConfigError, match=r"^rotor: the 3 rotors .* rank 3 < 4"):
        vehicle_from_mapping({**data, "rotor": data["rotor"][:3]})  # type: ignore[index]


def test_hover_check_names_the_limiting_rotor() -> None:
    data = _quad()
    rotors = [{**r, "thrust_max_n": 3.0} for r in data["rotor"]]  # type: ignore[attr-defined]
    v = vehicle_from_mapping({**data, "rotor": rotors})  # 4 x 3 N lifts 1 kg (9.81 N) with a margin
    np.testing.assert_allclose(hover_thrusts_n(v, G), G / 4, atol=EXACT_TOL)
    rotors[3] = {**rotors[3], "thrust_max_n": 2.4}
    with pytest.raises(ConfigError, match=r"^rotor\[3\]\.thrust_max_n: the vehicle cannot hover within its "
                       r"limits: hovering \(m g = 9\.81 N\) needs 2\.453 N on rotor\[3\], above its "
                       r"thrust_max_n = 2\.4 N$"):
        vehicle_from_mapping({**data, "rotor": rotors})
    # total thrust enough, but the minimum-norm share of one rotor is not: move one rotor inwards
    uneven = [dict(r) for r in data["rotor"]]  # type: ignore[attr-defined]
    uneven[0]["position_m"] = [0.05, 0.0, 0.0]
    f = hover_thrusts_n(vehicle_from_mapping({**data, "rotor": uneven}), G)
    assert f.max() > G / 4 * 1.05 and f.sum() == pytest.approx(G)
    limit = 0.5 * (f.max() + G / 4)
    with pytest.raises(ConfigError, match=r"^rotor\[\d\]\.thrust_max_n: the vehicle cannot hover"):
        vehicle_from_mapping({**data, "rotor": [{**r, "thrust_max_n": limit} for r in uneven]})
    heavy_min = [{**r, "thrust_min_n": 3.0} for r in data["rotor"]]  # type: ignore[attr-defined]
    with pytest.raises(ConfigError, match=r"^rotor\[\d\]\.thrust_min_n: the vehicle cannot hover .* below"):
        vehicle_from_mapping({**data, "rotor": heavy_min})


def test_sub_vehicle_errors() -> None:
    t = preset("transport")
    data = describe(t)
    rotors = [{k: v for k, v in r.items() if v is not None} for r in data["rotor"]]
    base = {k: data[k] for k in ("name", "mass_kg", "inertia_kg_m2", "drag_n_per_m_s")}
    partial = [dict(r) for r in rotors]
    del partial[5]["uav"]
    with pytest.raises(ConfigError, match=r"^rotor\[5\]\.uav: given on some rotors but not on this one"):
        vehicle_from_mapping({**base, "rotor": partial})
    three = [dict(r) for r in rotors]
    three[3]["uav"] = 2
    with pytest.raises(ConfigError, match=r"^rotor\[0\]\.uav: sub-vehicle 1 has 3 rotors"):
        vehicle_from_mapping({**base, "rotor": three})
    singular = [dict(r) for r in rotors]
    for i in range(4):  # UAV 1's four rotors all spin the same way: no yaw moment of its own
        singular[i]["spin"] = 1
    with pytest.raises(ConfigError,
                       match=r"^rotor\[0\]\.uav: sub-vehicle 1's mixing matrix \(eq. \(16\)\) is singular"):
        vehicle_from_mapping({**base, "rotor": singular})
    # the same rotors without uav: minimum-norm thrusts, a valid vehicle
    plain = vehicle_from_mapping({**base, "rotor": [{k: v for k, v in r.items() if k != "uav"} for r in rotors]})
    assert not plain.has_sub_vehicles
    np.testing.assert_allclose(allocation(plain).config, t.effectiveness(), atol=0)


def test_sub_vehicle_allocation_handles_tilted_rotors() -> None:
    # Two tilted quads: G_k = E_k M_k^-1, and E = G P still holds.
    s, c = np.sin(0.2), np.cos(0.2)
    rotors = []
    for k, cy in ((1, 0.5), (2, -0.5)):
        for (dx, dy), spin in zip(((0.2, 0.0), (0.0, 0.2), (-0.2, 0.0), (0.0, -0.2)), (1, -1, 1, -1), strict=True):
            rotors.append(_rotor(position_m=[dx, cy + dy, 0.0], axis=[s, 0.0, c],
                                 spin=spin, thrust_max_n=10.0, uav=k))
    v = vehicle_from_mapping(_quad(rotor=rotors, mass_kg=2.0))
    a = allocation(v)
    np.testing.assert_allclose(a.config @ a.mix, v.effectiveness(), atol=EXACT_TOL)
    w = np.array([2.0 * G, 0.1, -0.2, 0.05])
    np.testing.assert_allclose(v.effectiveness()[2:6] @ (a.unmix @ (a.B @ w)), w, atol=EXACT_TOL)


def test_vehicle_files_load_and_errors_name_the_file(tmp_path: Path) -> None:
    p = _write(tmp_path, HEXA_TOML + hexa_rotor_tables())
    v = load_vehicle(p)
    assert v.name == "test-hexa" and v.n_rotors == 6
    np.testing.assert_allclose(hover_thrusts_n(v, G), 2.4 * G / 6, atol=EXACT_TOL)
    assert resolve_vehicle(str(p)) == v
    assert resolve_vehicle("v.toml", tmp_path) == v
    bad = _write(tmp_path, HEXA_TOML.replace("2.4", "-2.4") + hexa_rotor_tables(), "bad.toml")
    with pytest.raises(ConfigError, match=re.escape(f"{bad}: mass_kg: must be finite and > 0")):
        load_vehicle(bad)
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_vehicle(_write(tmp_path, "name = \n", "broken.toml"))
    with pytest.raises(ConfigError, match=r"^nope: no such preset or file \(presets: acsl-x8, jmavsim-quad, "
                       r"transport"):
        resolve_vehicle("nope")


def test_qukf_vehicles_lists_the_presets(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["vehicles"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split()[:4] == ["name", "mass", "(kg)", "rotors"] and "thrust per rotor (N)" in lines[0]
    rows = {ln.split()[0]: ln.split() for ln in lines[1:4]}
    assert rows["transport"][1:6] == ["3.49", "8", "0", "to", "8.75"]
    assert rows["acsl-x8"][1:6] == ["1.92", "8", "0.3", "to", "9.5"]
    assert rows["jmavsim-quad"][1:6] == ["0.8", "4", "0", "to", "4"]


def test_qukf_vehicles_shows_one_in_full(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["vehicles", "transport"]) == 0
    out = capsys.readouterr().out
    assert "vehicle transport (preset)" in out and "mass_kg           3.49 kg" in out
    assert "sub-vehicles" in out and "m g = 34.24 N" in out and out.count("8.75") >= 8
    p = _write(tmp_path, HEXA_TOML + hexa_rotor_tables() + "[control]\nbackstepping_k1 = 3.0\n")
    assert main(["vehicles", str(p)]) == 0
    out = capsys.readouterr().out
    assert f"vehicle test-hexa (file {p})" in out and "backstepping_k1 = 3.0" in out
    assert "minimum-norm rotor thrusts" in out


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (HEXA_TOML.replace("2.4", "0.0") + hexa_rotor_tables(), "mass_kg: must be finite and > 0"),
        (HEXA_TOML + hexa_rotor_tables().replace("spin = -1", "spin = 2", 1), "rotor[1].spin: must be +1 or -1"),
        (HEXA_TOML + hexa_rotor_tables(t_max=3.0), "rotor[0].thrust_max_n: the vehicle cannot hover"),
        (HEXA_TOML + hexa_rotor_tables() + "[control]\nfntsmc_rho = 1.5\n", "control.fntsmc_rho: must be in (0, 1)"),
        (HEXA_TOML + hexa_rotor_tables() + "[control]\nbackstepping_k3 = 1.0\n",
         "control.backstepping_k3: unknown key"),
        (HEXA_TOML + hexa_rotor_tables(c_m=0.0), "rotor: the 6 rotors cannot produce"),
    ],
)
def test_a_bad_vehicle_file_is_one_line_and_exit_2(text: str, message: str, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    p = _write(tmp_path, text)
    assert main(["vehicles", str(p)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"qukf: error: {p}: ") and message in err and len(err.splitlines()) == 1


def test_the_installed_command_reports_a_bad_vehicle_without_a_traceback(tmp_path: Path) -> None:
    p = _write(tmp_path, HEXA_TOML + hexa_rotor_tables().replace("[0.0, 0.0, 1.0]", "[0.0, 0.0, 1.5]", 1))
    axis = f"{p}: rotor[0].axis: must be a unit vector"
    for args, message in ((["vehicles", str(p)], axis), (["simulate", "--vehicle", str(p)], f"--vehicle: {axis}"),
                          (["vehicles", "nope"], "nope: no such preset or file")):
        proc = subprocess.run([sys.executable, "-m", "qukf.cli", *args], cwd=tmp_path, capture_output=True,
                              text=True, timeout=120)
        assert proc.returncode == EXIT_BAD_INPUT, args
        assert "Traceback" not in proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"qukf: error: {message}"), proc.stderr


def test_describe_spells_out_every_field() -> None:
    d = describe(preset("jmavsim-quad"))
    assert set(d["rotor"][0]) == {"position_m", "axis", "spin", "torque_per_thrust_m", "thrust_min_n",
                                  "thrust_max_n", "uav"}
    assert d["drag_n_per_m_s"] == [0.0, 0.0, 0.0] and d["control"] == {} and d["n_rotors"] == 4
    assert d["hover_thrusts_n"] == pytest.approx([0.8 * G / 4] * 4)


def test_the_vehicles_package_is_plain_data() -> None:
    # qukf.vehicles imports only qukf.configio (with its writer, qukf._io) and numpy (the
    # simulation, the controllers and the estimators may all read a vehicle).
    probe = ("import qukf.vehicles, qukf.vehicles.text, sys\n"
             "print('\\n'.join(m for m in sys.modules if m.startswith('qukf') or m in ('numba', 'scipy')))")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=120)
    loaded = set(proc.stdout.split())
    assert loaded <= {"qukf", "qukf._io", "qukf.configio", "qukf.vehicles", "qukf.vehicles.files",
                      "qukf.vehicles.model", "qukf.vehicles.text"}, loaded


PRESETS = Path(__file__).resolve().parents[1] / "src" / "qukf" / "vehicles" / "presets"


def _transport_with_yaw_lever(tmp_path: Path, torque_per_thrust_m: float) -> Path:
    text = (PRESETS / "transport.toml").read_text()
    path = tmp_path / "weak-yaw.toml"
    path.write_text(re.sub(r"torque_per_thrust_m = [0-9.e-]+", f"torque_per_thrust_m = {torque_per_thrust_m!r}", text)
                    .replace('name = "transport"', 'name = "weak-yaw"'))
    return path


def test_a_vehicle_that_cannot_hold_hover_with_a_margin_is_refused_naming_the_axis(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # the transport's yaw comes from the rotors' drag torque alone: 1e-4 m of it per newton leaves
    # 0.0034 N m, 0.001 rad/s^2 about its 3.277 kg m^2
    assert main(["vehicles", str(_transport_with_yaw_lever(tmp_path, 1e-4))]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the vehicle cannot hold hover with a margin" in err, err
    assert "+Mz: 0.00342 N m (0.00104 rad/s^2, below 0.01)" in err and "-Mz: 0.00342 N m" in err, err


def test_a_marginal_vehicle_is_shown_with_a_warning(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _transport_with_yaw_lever(tmp_path, 0.004)  # a quarter of the transport's: 0.042 rad/s^2
    assert main(["vehicles", str(path)]) == 0
    out = capsys.readouterr().out
    assert "warning           vehicle weak-yaw: marginal control authority at hover: +Mz: 0.137 N m " \
           "(0.0418 rad/s^2, below 0.1)" in out, out
    assert "  Mz  +0.1369 / -0.1369 N m  (+0.0418 / -0.0418 rad/s^2)" in out
    assert not authority_warnings(preset("transport"))  # the presets are not marginal


def test_an_implausible_mass_is_refused_unless_allowed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # two tonnes on four 12 kN rotors: it would fly, but no multirotor weighs that much
    heavy = _quad(name="heavy", mass_kg=2000.0, inertia_kg_m2=[[20.0, 0.0, 0.0], [0.0, 20.0, 0.0], [0.0, 0.0, 40.0]],
                  rotor=[_rotor(position_m=p, spin=s, thrust_max_n=12000.0) for p, s in
                         (([0.2, 0.0, 0.0], 1), ([0.0, 0.2, 0.0], -1), ([-0.2, 0.0, 0.0], 1), ([0.0, -0.2, 0.0], -1))])
    path = tmp_path / "heavy.toml"
    path.write_text(tomli_w.dumps(heavy))
    assert main(["vehicles", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "mass_kg: 2000 kg is not a multirotor's mass (1 g to 1000 kg); pass " \
        "--allow-implausible to fly it anyway" in err, err
    assert main(["vehicles", str(path), "--allow-implausible"]) == 0
    assert "mass_kg           2000 kg" in capsys.readouterr().out
    with pytest.raises(ConfigError, match="not a multirotor's mass"):  # the flag held for that command only
        resolve_vehicle(str(path))

"""`mtaps rao` and `sea.hydro.box_rao`: a box hull's RAOs from Capytaine against the
closed-form `sea.rao.BoxHull` of the same box (docs/seas.md), the phase and heading
conventions, the CSV table, and the errors before any solve. The BEM tests need the
`[hydro]` extra; the missing-extra test runs without it."""

import math
import sys

import numpy as np
import pytest

from mtaps_jax._errors import ParameterError
from mtaps_jax.cli import main
from mtaps_jax.sea.hydro import INSTALL, HydroBox, box_rao
from mtaps_jax.sea.rao import BoxHull, G, rao_csv, read_rao_csv

BOX = (60.0, 14.0, 4.5)  # the crane ship's box, m
LONG, SHORT = 0.1, 1.6
"""rad/s: a long wave (6.2 km, 100 ship lengths) and a short one (24 m, 0.4 of the
length: the shortest the default 2 m panels resolve with margin)."""
OMEGA = np.concatenate([[LONG, 0.15, 0.2, 0.3, 0.4], np.linspace(0.42, 0.56, 15), [0.6, 0.7, 0.9, 1.1, 1.3, SHORT]])
"""Dense (0.01 rad/s) about the roll resonance (0.48 rad/s), coarse elsewhere."""
HEADINGS = np.array([-90.0, 0.0, 45.0, 90.0, 180.0])
AGREE_MAX_OMEGA = 0.5
"""rad/s: waves of at least 4 ship lengths (246 m), below the heave and pitch
resonances (about 0.9 rad/s), where the closed form's hydrodynamics is meant to hold."""

LONG_TOL = 1e-3
"""Heave - 1 and pitch / slope - 1 at LONG (measured 1.2e-4 and 1.3e-4: the quasi-static
response of a wave 100 lengths long)."""
ROLL_LONG_TOL = 0.05
"""Roll / slope - 1 at LONG in beam seas (measured 0.021): the roll resonance's
quasi-static amplification at w / w_n = 0.21 is 1 / (1 - 0.043), 4.5 %."""
SHORT_HEAVE = 0.03
"""|heave| at SHORT in head seas, m/m (measured 0.015; the long-wave value is 1)."""
SHORT_SLOPE_FRACTION = 0.06
"""|pitch| in head seas and |roll| in beam seas at SHORT, as a fraction of the wave slope
k (measured 0.002 and 0.043; in long waves both equal the slope)."""
AGREE_TOL = 0.03
"""Relative difference of Capytaine's heave and pitch from the closed form for w <=
AGREE_MAX_OMEGA at headings 0, 45 and 180 (measured at most 0.022, pitch and heave at
0.5 rad/s in head seas): the closed form's approximate hydrodynamics."""
ROLL_AGREE_MAX_OMEGA = 0.15
ROLL_AGREE_TOL = 0.06
"""Relative difference of roll from the closed form of the same natural period and
damping for w <= 0.15 rad/s in beam seas (measured 0.018 at 0.1 and 0.040 at 0.15
rad/s; 0.070 at 0.2). Nearer the resonance they part further: Capytaine's peak is 0.064
rad/m against the closed form's 0.107, the wide box's roll excitation falling below the
wave slope's moment as the wave shortens (`test_roll_differs_from_the_closed_form_by_its_excitation`)."""
EXCITATION_MAX_OMEGA = 0.6
"""rad/s: up to past the roll resonance (0.48), where the roll is 60 % of its peak."""
EXCITATION_LONG_TOL = 0.05
"""1 - the effective roll excitation at LONG (measured 0.022: exp(-k T) = 0.995 there,
and the diffraction moment's share)."""
EXCITATION_TOL = 0.01
"""Relative difference of Capytaine's beam-sea roll from the closed form's with its
exp(-k T) excitation replaced by Capytaine's effective roll excitation (measured at
most 0.0031, at 0.6 rad/s; 0.0005 at the resonance; 0.11 at 0.9 rad/s, which the test
leaves out: the coefficient's sway-free equation omits the radiation damping's sway
coupling, whose share there was not measured): the same inertia,
stiffness and damping, so that the excitation is the only difference; at the
resonance the coefficient is 0.54 against exp(-k T) = 0.90 (docs/seas.md)."""
ROLL_PEAK_TOL = 0.03
"""Relative distance of Capytaine's roll peak (beam seas) from its own roll natural
frequency (measured 0.007): the 0.01 rad/s grid (2 %) and the peak's shift by the added
damping and the excitation's growth with frequency."""
PHASE_TOL_DEG = 1.0
"""Pitch and heave phases at LONG from docs/seas.md's (measured within 1e-4 deg) and
roll's from the closed form's (-92.48 deg, the damped oscillator's lag; measured 0.01
deg)."""
SYMMETRY_TOL = 1e-9
"""A box is symmetric about its centreline: roll at -mu is minus roll at mu (measured
2e-16 rad/m)."""


def test_missing_capytaine_names_the_extra(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "capytaine", None)  # `import capytaine` raises ImportError
    with pytest.raises(ParameterError, match=r'pip install -e "\.\[hydro\]"'):
        box_rao(HydroBox(*BOX), [0.2, 0.4], [0.0])
    out = tmp_path / "r.csv"
    assert main(["rao", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mtaps: error:") and INSTALL in err[0]
    assert not out.exists()


@pytest.mark.parametrize("box, match", [
    (HydroBox(60.0, -14.0, 4.5), "beam must be a positive"),
    (HydroBox(60.0, 14.0, 4.5, cog_height=7.0), "capsize"),
    (HydroBox(60.0, 14.0, 4.5, roll_damping=1.2), "roll_damping"),
    (HydroBox(60.0, 14.0, 4.5, panel=5.0), "give a smaller one"),
])
def test_bad_box_is_refused_before_capytaine(box, match, monkeypatch):
    monkeypatch.setitem(sys.modules, "capytaine", None)  # the check comes first
    with pytest.raises(ParameterError, match=match):
        box_rao(box, [0.2, 0.4], [0.0])


def test_default_centre_of_gravity_gives_a_stable_box():
    box = HydroBox(*BOX)
    assert 0 < box.kg() < box.km()
    assert box.km() == pytest.approx(0.5 * 4.5 + 14.0**2 / (12 * 4.5))


@pytest.fixture(scope="module")
def solved():
    pytest.importorskip("capytaine")
    box = HydroBox(*BOX)
    result = box_rao(box, OMEGA, HEADINGS)
    closed = BoxHull(*BOX, block=1.0, roll_period=result.roll_period, roll_damping=box.roll_damping)
    return result, closed


def _at(result, heading):
    return result.table(OMEGA, heading)


def test_long_waves_heave_one_and_pitch_the_slope(solved):
    result, _ = solved
    k = LONG**2 / G
    for mu in (0.0, 45.0, 180.0):
        H = _at(result, mu)
        assert abs(abs(H[2, 0]) - 1.0) < LONG_TOL, mu
        assert abs(abs(H[1, 0]) / (k * abs(math.cos(math.radians(mu)))) - 1.0) < LONG_TOL, mu
    assert abs(abs(_at(result, 90.0)[2, 0]) - 1.0) < LONG_TOL
    assert abs(abs(_at(result, 90.0)[0, 0]) / k - 1.0) < ROLL_LONG_TOL


def test_short_waves_vanish(solved):
    result, _ = solved
    k = SHORT**2 / G
    head, beam = _at(result, 180.0), _at(result, 90.0)
    assert abs(head[2, -1]) < SHORT_HEAVE
    assert abs(head[1, -1]) < SHORT_SLOPE_FRACTION * k
    assert abs(beam[0, -1]) < SHORT_SLOPE_FRACTION * k


def test_heave_and_pitch_agree_with_the_closed_form_in_long_waves(solved):
    result, closed = solved
    sel = OMEGA <= AGREE_MAX_OMEGA
    for mu in (0.0, 45.0, 180.0):
        H, C = _at(result, mu), closed(OMEGA, mu)
        for axis in (1, 2):  # pitch, heave
            rel = np.abs(H[axis, sel] - C[axis, sel]) / np.abs(C[axis, sel])
            assert rel.max() < AGREE_TOL, (mu, axis, rel.max())


def test_roll_agrees_in_long_waves_and_peaks_at_its_own_natural_period(solved):
    result, closed = solved
    H, C = _at(result, 90.0), closed(OMEGA, 90.0)
    sel = OMEGA <= ROLL_AGREE_MAX_OMEGA
    assert (np.abs(H[0, sel] - C[0, sel]) / np.abs(C[0, sel])).max() < ROLL_AGREE_TOL
    peak = OMEGA[np.argmax(np.abs(H[0]))]
    assert abs(peak / (2 * math.pi / result.roll_period) - 1.0) < ROLL_PEAK_TOL
    assert 12.5 < result.roll_period < 13.5  # the default centre of gravity's purpose (GM_PER_BEAM)


def test_roll_differs_from_the_closed_form_by_its_excitation(solved):
    """The closed form's 1-dof roll with Capytaine's effective roll excitation (sway
    free, Froude-Krylov and diffraction) in place of its exp(-k T) is Capytaine's roll:
    the peaks' 0.064 against 0.107 rad/m is the excitation, not the damping or the
    inertia."""
    result, closed = solved
    sel = OMEGA <= EXCITATION_MAX_OMEGA
    kappa = np.exp(-OMEGA**2 / G * BOX[2])
    H, C = _at(result, 90.0)[0], closed(OMEGA, 90.0)[0] * result.roll_excitation / kappa
    rel = np.abs(np.abs(H[sel]) - np.abs(C[sel])) / np.abs(H[sel])
    assert rel.max() < EXCITATION_TOL, rel.max()
    peak = np.argmax(np.abs(H))
    assert 0.5 < result.roll_excitation[peak] < 0.6  # measured 0.54 (docs/seas.md)
    assert abs(result.roll_excitation[0] - 1.0) < EXCITATION_LONG_TOL  # long waves: the full slope
    assert abs(result.roll_excitation_heading) == 90.0


def test_no_roll_excitation_without_a_beam_sea_heading():
    pytest.importorskip("capytaine")
    result = box_rao(HydroBox(30.0, 7.0, 2.25, panel=2.25), [0.3, 0.6, 0.9], [0.0, 45.0])
    assert result.roll_excitation is None and result.roll_excitation_heading is None


def test_phases_follow_the_documented_convention(solved):
    """docs/seas.md: pitch leads the wave by 90 deg in following seas and lags it by 90
    deg in head seas; heave is in phase; roll has the closed form's phase (a lag of 90
    deg and the oscillator's). Capytaine's own (e^{-iwt}) phases have the other sign."""
    result, closed = solved
    following, head, beam = _at(result, 0.0), _at(result, 180.0), _at(result, 90.0)
    assert np.degrees(np.angle(following[1, 0])) == pytest.approx(90.0, abs=PHASE_TOL_DEG)
    assert np.degrees(np.angle(head[1, 0])) == pytest.approx(-90.0, abs=PHASE_TOL_DEG)
    assert np.degrees(np.angle(head[2, 0])) == pytest.approx(0.0, abs=PHASE_TOL_DEG)
    roll_closed = np.degrees(np.angle(closed(OMEGA, 90.0)[0, 0]))
    assert np.degrees(np.angle(beam[0, 0])) == pytest.approx(roll_closed, abs=PHASE_TOL_DEG)
    mirrored = _at(result, -90.0)
    assert np.abs(mirrored[0] + beam[0]).max() < SYMMETRY_TOL
    assert np.abs(mirrored[1:] - beam[1:]).max() < SYMMETRY_TOL


def test_csv_reproduces_the_table(solved, tmp_path):
    result, _ = solved
    path = tmp_path / "rao.csv"
    path.write_text(rao_csv(result.table, result.table.omega, result.table.heading_deg))
    back = read_rao_csv(path)
    np.testing.assert_allclose(back.omega, result.table.omega, rtol=1e-9)
    np.testing.assert_allclose(back.heading_deg, result.table.heading_deg, rtol=1e-9)
    # 10 significant digits in amplitude and phase (deg)
    np.testing.assert_allclose(back.values, result.table.values, rtol=1e-8, atol=1e-12)


def test_command_writes_the_table(tmp_path, capsys):
    pytest.importorskip("capytaine")
    out = tmp_path / "rao.csv"
    argv = ["rao", "--box", "30,7,2.25", "--omega", "0.3,0.9,3", "--headings", "0,90", "--panel", "2.25",
            "--out", str(out)]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "roll natural period" in err
    assert "effective roll excitation at the roll resonance, heading 90 deg" in err  # 0.68 rad/s is in the grid
    back = read_rao_csv(out)
    direct = box_rao(HydroBox(30.0, 7.0, 2.25, panel=2.25), [0.3, 0.6, 0.9], [0.0, 90.0])
    np.testing.assert_allclose(back.values, direct.table.values, rtol=1e-8, atol=1e-12)
    assert main(argv) == 2  # an existing file is kept without --force
    assert "exists" in capsys.readouterr().err

"""The PDS force-plate reader and the sway measures (dos Santos et al. 2017, PeerJ 5:e3626)."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dipfit.io import DataError
from dipfit.io.forceplate import SwayMeasures, read_pds_grf, sway_measures, sway_statistics

SHIPPED = Path(__file__).resolve().parents[1] / "data" / "human" / "PDS13OR1grf.txt"


def test_cop_matches_the_files_own_net_cop():
    recording = read_pds_grf(SHIPPED)
    raw = pd.read_csv(SHIPPED, sep="\t")
    # The file's COPNET_X and _Z have 6 decimals: agreement to 1e-5 m is agreement to its rounding.
    np.testing.assert_allclose(recording.cop, raw.COPNET_X, atol=1e-5)
    np.testing.assert_allclose(recording.cop_ml, raw.COPNET_Z, atol=1e-5)
    assert recording.time[-1] == pytest.approx(60.0, abs=0.02)  # 60 s at 100 Hz (SOURCE.md)
    # Subject 13 weighs 65.35 kg (SOURCE.md): the plates carry the body weight.
    assert recording.fy.mean() / 9.81 == pytest.approx(65.35, rel=0.02)


@pytest.mark.parametrize("trial", ["PDS13OR1", "PDS13CR1"])
def test_sway_measures_reproduce_the_data_set_authors_values(pds, trial):
    """PDSinfoCOP.txt: the authors' own COPvelo [cm/s], COParea [cm^2] and COPmfreq [Hz] for each
    trial (dos Santos et al. 2017, figshare 10.6084/m9.figshare.4525082). The issue's acceptance
    is 1 %; measured: velocity 0.01-0.02 %, area 0.002 %, mean frequency 0.06-0.13 %."""
    # PDSinfoCOP_PDS13.txt holds PDSinfoCOP.txt's header and these two trials' rows (SOURCE.md);
    # the eyes-open file is the shipped one, the eyes-closed one is stored xz-compressed.
    published = pd.read_csv(pds("PDSinfoCOP_PDS13.txt"), sep="\t").set_index("Trial").loc[trial]
    name = f"{trial}grf.txt" if trial == "PDS13OR1" else f"{trial}grf.txt.xz"
    measures = read_pds_grf(pds(name)).sway()
    assert measures.path_velocity_m_s * 100 == pytest.approx(published.COPvelo, rel=0.01)
    assert measures.ellipse_area_m2 * 1e4 == pytest.approx(published.COParea, rel=0.01)
    assert measures.mean_frequency_hz == pytest.approx(published.COPmfreq, rel=0.01)
    # The antero-posterior path alone is 0.63-0.88 of the 2-D one (the report of 0.1).
    assert 0.5 < measures.path_velocity_ap_m_s / measures.path_velocity_m_s < 0.95


def test_prietos_mean_frequency_is_not_the_authors_copmfreq():
    """Prieto et al. (1996)'s MFREQ = MVELO / (2 pi MDIST) is about twice COPmfreq on these data:
    the authors' value is the spectral mean frequency, not the circle-model one."""
    recording = read_pds_grf(SHIPPED)
    measures = recording.sway()
    distance = np.hypot(recording.cop - recording.cop.mean(), recording.cop_ml - recording.cop_ml.mean()).mean()
    prieto = measures.path_velocity_m_s / (2 * np.pi * distance)
    assert 1.8 < prieto / measures.mean_frequency_hz < 2.2


def test_known_signals():
    """A CoP going round a circle of radius r at f Hz for whole periods: path speed 2 pi r f;
    covariance r^2/2 I, so the 95 % ellipse's area tends to pi chi2(0.95, 2) r^2 / 2 (chi2 = 5.991,
    the F form's large-n limit); the AP signal alone: RMS r/sqrt(2), range 2r, path 4r a period,
    and one spectral line at f."""
    rate, f, r = 100.0, 0.5, 0.01
    t = np.arange(0, 40, 1 / rate)
    m = sway_measures(t, r * np.cos(2 * np.pi * f * t), r * np.sin(2 * np.pi * f * t))
    assert m.path_velocity_m_s == pytest.approx(2 * np.pi * r * f, rel=1e-3)
    assert m.ellipse_area_m2 == pytest.approx(np.pi * 5.991 * r**2 / 2, rel=2e-3)
    assert m.rms_ap_m == pytest.approx(r / np.sqrt(2), rel=1e-3)
    assert m.range_ap_m == pytest.approx(2 * r, rel=1e-6)
    assert m.path_velocity_ap_m_s == pytest.approx(4 * r * f, rel=2e-3)
    assert m.mean_frequency_ap_hz == pytest.approx(f, rel=0.02)  # Hann leakage around the line
    assert m.mean_frequency_hz == pytest.approx(f, rel=0.02)
    ap_only = sway_measures(t, r * np.cos(2 * np.pi * f * t))
    assert np.isnan(ap_only.path_velocity_m_s) and np.isnan(ap_only.ellipse_area_m2)
    assert ap_only.rms_ap_m == m.rms_ap_m


def test_old_keys_still_answer():
    recording = read_pds_grf(SHIPPED)
    measures = recording.sway()
    old = sway_statistics(recording.time, recording.cop)
    assert set(old) == set(SwayMeasures.OLD_KEYS)
    assert old["rms_m"] == measures["rms_m"] == measures.rms_ap_m == pytest.approx(np.std(recording.cop))
    assert old["mean_velocity_m_s"] == measures.path_velocity_ap_m_s
    assert measures.to_dict()["ellipse_area_m2"] == measures.ellipse_area_m2
    with pytest.raises(KeyError):
        measures["area"]


def test_gaps_and_bad_time_are_refused():
    t = np.arange(0, 10, 0.01)
    cop = 0.01 * np.sin(t)
    gap = cop.copy()
    gap[200:203] = np.nan
    with pytest.raises(DataError, match=r"3 samples are NaN \(the first at sample 200\)"):
        sway_measures(t, gap)
    with pytest.raises(DataError, match="even steps"):
        sway_measures(t[::-1], cop)


def test_a_file_that_is_not_a_pds_file_is_refused(tmp_path):
    bad = tmp_path / "x.txt"
    bad.write_text("a\tb\n1\t2\n")
    with pytest.raises(DataError, match="missing columns"):
        read_pds_grf(bad)

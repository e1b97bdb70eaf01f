import numpy as np
import pytest

from manipforce_lite.spectra import force_spectrum, noise_floor_psd


def _recording(extra=lambda t: 0.0 * t, seed=0):
    t = np.arange(0.0, 6.0, 0.005)  # 200 Hz
    slow = 2.0 * np.clip(t - 1.0, 0, 3)  # a press rising over 3 s
    return t, slow + extra(t) + np.random.default_rng(seed).normal(size=t.size) * 0.08


def test_a_slow_press_in_noise_has_nothing_fast_at_its_event():
    t, signal = _recording()
    s = force_spectrum(t, signal, 3.0, 0.08)
    assert s.floor_psd == pytest.approx(noise_floor_psd(0.08, 200.0)) == pytest.approx(2 * 0.08**2 / 200)
    assert s.power_below_slow > 0.9
    assert 0.6 < s.event_power_above_slow_over_noise < 1.5  # the noise alone
    # Far from the event, Welch's PSD sits on the noise floor.
    assert np.median(s.psd[s.freqs_hz > 20]) == pytest.approx(s.floor_psd, rel=0.3)


def test_a_10_ms_dip_carries_power_far_above_the_noise():
    t, signal = _recording(lambda t: -5.0 * ((t >= 3.0) & (t < 3.01)))
    assert force_spectrum(t, signal, 3.0, 0.08).event_power_above_slow_over_noise > 30


def test_bad_input_is_refused():
    t, signal = _recording()
    with pytest.raises(ValueError, match="equally long"):
        force_spectrum(t, signal[:-1], 3.0, 0.08)
    with pytest.raises(ValueError, match="within 0.25 s of the event"):
        force_spectrum(t, signal, 60.0, 0.08)

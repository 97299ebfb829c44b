"""The phase signals (Eqs. 2-3) against hand computations, and their periodicity."""

import math

import pytest
import torch

from core.errors import ConfigError
from core.phase import (clip_signal, clip_time, frame_times, frequency_set, latent_from_phases, linear_signal,
                        periodic_signal)


def lat(a, p, o):
    """The latent ``z (B, 3, M)`` of phase parameters ``a, p, o (B, M)``."""
    return latent_from_phases({"a": a, "p": p, "o": o})


def test_frequency_set_is_the_divisors_of_the_maximum():
    F = frequency_set(30, 128)
    assert sorted(set(F.tolist())) == [1, 2, 3, 5, 6, 10, 15, 30]
    assert F.min() == 1 and F.max() == 30 and len(F) == 128
    counts = [int((F == f).sum()) for f in (1, 2, 3, 5, 6, 10, 15, 30)]
    assert counts == [16] * 8
    assert all(30 % f == 0 for f in F.tolist())
    assert frequency_set(8, 4).tolist() == [1, 2, 4, 8]
    with pytest.raises(ConfigError, match="divisors"):
        frequency_set(30, 4)


def test_periodic_signal_by_hand():
    a, p, o = torch.tensor([[2.0, 0.5]]), torch.tensor([[0.25, 0.1]]), torch.tensor([[1.0, -1.0]])
    F = torch.tensor([1.0, 3.0])
    k = torch.tensor([[0.0, 0.5]])
    s = periodic_signal(lat(a, p, o), F, k)
    assert s.shape == (1, 4, 2)
    # phase 0 at k=0: 2 sin(2π·0.25) + 1 = 3; cos part: 2 cos(π/2) + 1 = 1
    assert s[0, 0, 0].item() == pytest.approx(3.0)
    assert s[0, 2, 0].item() == pytest.approx(1.0, abs=1e-6)
    # phase 1 at k=0.5: 0.5 sin(2π(1.5 + 0.1)) - 1
    assert s[0, 1, 1].item() == pytest.approx(0.5 * math.sin(2 * math.pi * 1.6) - 1)
    assert s[0, 3, 1].item() == pytest.approx(0.5 * math.cos(2 * math.pi * 1.6) - 1)
    assert periodic_signal(lat(a, p, o), F, k, cos=False).shape == (1, 2, 2)


def test_linear_signal_by_hand_and_continuity():
    a, p, o = torch.tensor([[2.0]]), torch.tensor([[0.125]]), torch.tensor([[0.5]])
    k = torch.tensor([[0.0, 0.5, 1.0]])
    s = linear_signal(lat(a, p, o), k)
    v_sin = 2 * math.sin(math.pi / 4) + 0.5
    v_cos = 2 * math.cos(math.pi / 4) + 0.5
    torch.testing.assert_close(s[0, 0], torch.tensor([0.0, 0.5 * v_sin, v_sin]))
    torch.testing.assert_close(s[0, 1], torch.tensor([0.0, 0.5 * v_cos, v_cos]))
    # At k = 1 the linear signal meets the periodic one at k = 0 and k = 1.
    F = torch.tensor([3.0])
    per = periodic_signal(lat(a, p, o), F, torch.tensor([[0.0, 1.0]]))
    torch.testing.assert_close(per[0, :, 0], s[0, :, 2])
    torch.testing.assert_close(per[0, :, 1], s[0, :, 2])


def test_period_exactness():
    g = torch.Generator().manual_seed(0)
    a, p, o = torch.rand(3, 16, generator=g), torch.rand(3, 16, generator=g), torch.randn(3, 16, generator=g)
    F = frequency_set(30, 16)
    k = torch.linspace(0, 1, 50)[None].repeat(3, 1)
    # float32 control values: k + 1 itself is rounded, so equal to float32 precision of the angle.
    z = lat(a, p, o)
    torch.testing.assert_close(periodic_signal(z, F, k + 1), periodic_signal(z, F, k), atol=5e-5, rtol=0)
    # float64 control values (what the synthesizer passes): exact however many periods have passed.
    k64 = k.double()
    base = periodic_signal(lat(a, p, o), F, k64)
    assert base.dtype == torch.float32
    for n in (1, 7, 3600):  # 3600 periods: an hour of a one-second cycle
        torch.testing.assert_close(periodic_signal(lat(a, p, o), F, k64 + n), base, atol=2e-6, rtol=0)


def test_clip_time_and_signal_layout():
    t_s, t_e, T = torch.tensor([4]), torch.tensor([12]), torch.tensor([17])
    k_per, k_lin, is_per = clip_time(t_s, t_e, T, frame_times(17))
    assert is_per[0].tolist() == [False] * 4 + [True] * 9 + [False] * 4
    assert k_per[0, 4].item() == 0.0 and k_per[0, 12].item() == 1.0
    torch.testing.assert_close(k_lin[0, :4], torch.tensor([0.0, 0.25, 0.5, 0.75]))
    torch.testing.assert_close(k_lin[0, 13:], torch.tensor([0.75, 0.5, 0.25, 0.0]))
    a, p, o = torch.rand(1, 4), torch.rand(1, 4), torch.randn(1, 4)
    F = frequency_set(6, 4)
    s = clip_signal(lat(a, p, o), F, t_s, t_e, T, frame_times(17))
    assert s.shape == (1, 8, 17)
    assert torch.all(s[0, :, 0] == 0) and torch.all(s[0, :, 16] == 0)  # ramps start and end at zero
    # Continuous at the joins: the value at t_s equals the ramp's end.
    torch.testing.assert_close(s[0, :, 4], linear_signal(lat(a, p, o), torch.ones(1, 1))[0, :, 0])


def test_no_lead_in_or_lead_out():
    a, p, o = torch.rand(1, 4), torch.rand(1, 4), torch.randn(1, 4)
    F = frequency_set(6, 4)
    s = clip_signal(lat(a, p, o), F, torch.tensor([0]), torch.tensor([9]), torch.tensor([10]), frame_times(10))
    k = torch.linspace(0, 1, 10)[None]
    torch.testing.assert_close(s, periodic_signal(lat(a, p, o), F, k))


def test_denser_sampling_interleaves():
    a, p, o = torch.rand(1, 4), torch.rand(1, 4), torch.randn(1, 4)
    F = frequency_set(6, 4)
    args = (lat(a, p, o), F, torch.tensor([3]), torch.tensor([13]), torch.tensor([20]))
    base = clip_signal(*args, frame_times(20))
    dense = clip_signal(*args, frame_times(40, step=0.5))
    torch.testing.assert_close(dense[..., ::2], base)

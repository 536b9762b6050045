"""The simulated sensors' stream: SensorSim.sample draws its noise in blocks ahead and gives the
bits of drawing each tick's in turn, as its docstring states the order."""
import numpy as np
import pytest

from gimbalgen import abi, sensors


def _bits(a):
    return np.asarray(a, np.float64).view(np.uint64)


def test_sample_draws_ahead_the_stream_of_one_tick_at_a_time(params):
    """Across block ends, with samples clipped at full scale, and truths that are NaN, inf or
    -0.0 (compared as bits: the sign of a zero and NaN count); the biases of the last sample
    too."""
    rng = np.random.default_rng(8)
    n = 2 * sensors.SensorSim.BLOCK + 300
    tr = rng.normal(size=(n, sensors.N_TRUTH))
    for sl in (slice(0, 4), slice(sensors.N_TRUTH - 4, None)):
        tr[:, sl] /= np.linalg.norm(tr[:, sl], axis=1)[:, None]
    tr[::5, 4:7] *= 1e3                      # gyro0 beyond its full scale
    tr[7::97, 7:10] = np.nan                 # f0
    tr[11::89, 10:13] = np.inf               # omega3
    tr[13::83, 4:7] = -0.0                   # omega0
    sim, ref = sensors.SensorSim(params, 4), sensors.SensorSim(params, 4)
    b = [ref.bg0, ref.bg3, ref.ba0, ref.ba3]
    sd = (ref.sgb, ref.sgb, ref.sab, ref.sab)
    lim = (ref.wmax, ref.wmax, ref.amax, ref.amax)
    clipped = 0
    for row in tr:
        truth = sensors.split_truth(row)
        with np.errstate(invalid="ignore"):         # NaN and inf through the rotations
            got = sim.sample(truth)
            ax = sensors.in_sensor_axes(params, truth)
        for i in range(4):
            b[i] = b[i] + ref.rng.normal(0, sd[i], 3)
        w0, w3, a0, a3 = (np.clip(ax[k] + b[i] + ref.rng.normal(0, s, 3), -lim[i], lim[i])
                          for i, (k, s) in enumerate((("omega0", ref.sg), ("omega3", ref.sg),
                                                      ("f0", ref.sa), ("f3", ref.sa))))
        q = np.round(ax["q"] / ref.res) * ref.res
        want = abi.SENSORS.pack(dict(omega0=w0, acc0=a0, omega3=w3, acc3=a3, q=q))
        assert np.array_equal(_bits(got), _bits(want))
        clipped += np.any(np.abs(w0) == ref.wmax)
    assert clipped >= 0.19 * n
    for name, want in zip(("bg0", "bg3", "ba0", "ba3"), b):
        assert np.array_equal(_bits(getattr(sim, name)), _bits(want))


def test_the_biases_are_read_only_and_sample_many_refuses_a_stream_drawn_ahead(params):
    sim = sensors.SensorSim(params, 4)
    with pytest.raises(AttributeError):
        sim.bg0 = np.zeros(3)
    truth = sensors.split_truth(np.r_[1.0, np.zeros(sensors.N_TRUTH - 5), 1.0, 0, 0, 0])
    sim.sample(truth)
    with pytest.raises(ValueError, match="sample_many after sample"):
        sensors.sample_many(sim, np.zeros((10, sensors.N_TRUTH)))

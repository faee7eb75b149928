"""The batch pass (``fg-batch``) reports its own smoothed sigmas (issue 11.8): the fixed-lag
sigma saw only the past and ``lag_s`` of the future, so it overstated the smoothed error
(every real run had 100 % of its epochs inside the reported 95 % ellipse)."""

from __future__ import annotations

import numpy as np

from agrinav_fg import FgBackend

OUTAGE_S = (40.0, 70.0)


def test_batch_sigma_is_the_smoothed_marginal_bridging_an_outage(make_drive):
    d = make_drive(100.0, seed=5, outage=OUTAGE_S, speeds=False)
    online = FgBackend().run(d.stream)
    batch = FgBackend(batch=True).run(d.stream)
    np.testing.assert_allclose(batch.t_s, online.t_s)
    inside = np.flatnonzero((batch.t_s > OUTAGE_S[0]) & (batch.t_s < OUTAGE_S[1]))
    s_on = np.hypot(*online.sigma_en_m[inside].T)
    s_b = np.hypot(*batch.sigma_en_m[inside].T)
    # at-time: largest at the outage's end; smoothed: bridged from both ends, largest
    # near its middle and well below the at-time sigma at the end
    assert int(np.argmax(s_on)) >= len(inside) - 6
    mid = abs(float(batch.t_s[inside[int(np.argmax(s_b))]]) - 0.5 * sum(OUTAGE_S))
    assert mid < 6.0
    assert s_b[-1] < 0.8 * s_on[-1]
    # and with fixes the smoothed sigma is never above the at-time one
    assert np.all(np.hypot(*batch.sigma_en_m.T) <= np.hypot(*online.sigma_en_m.T) * 1.001 + 1e-6)

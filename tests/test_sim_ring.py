"""The oracle's shell against the thin-ring result (issue 38; `scripts/ring_check.py` runs more pairs)."""

import pytest

pytest.importorskip("mujoco")


@pytest.mark.sim
def test_a_pinched_ring_deflects_as_the_thin_ring_formula_says():
    """A ring 30 mm in radius, 0.5 mm wall, as long as the pad is wide, pinched by the two pads at the oracle's
    mesh size (20 sections around): its diametral deflection in the linear range is within 20 % of
    (π/4 − 2/π) F R³ / (E′ I), and grows in proportion to the load."""
    from jaxwork.gripper import ParallelJawGripper
    from jaxwork.sim.ring import RingShell, measure_ring, ring_deflection

    b = ParallelJawGripper().pad_width
    ring = RingShell(radius=0.03, wall=0.0005, length=b, sections=20, rings=3)
    unit = ring_deflection(1.0, ring.radius, ring.wall, b, ring.young, ring.poisson)
    small, large = measure_ring(ring, [0.005 * ring.radius / unit, 0.01 * ring.radius / unit])
    for r in (small, large):
        assert r["settled"]
        assert r["delta"] / r["expected"] == pytest.approx(1.0, abs=0.2)
    assert large["delta"] / small["delta"] == pytest.approx(2.0, rel=0.1)

"""`cfkit sim preview`'s scene draws: one seed, each room its own scenes."""

from cfkit.sim.preview import render_previews


def _targets(environment: str, seed: int) -> list[tuple[float, float, float]]:
    """Where the target is drawn (pixel, distance), to 0.1 px and 1 mm: rooms differ in float rounding anyway."""
    _, notes = render_previews(environment, seed, 3)
    return [(round(n["u"], 1), round(n["v"], 1), round(n["distance_m"], 3)) for n in notes]


def test_two_rooms_at_one_seed_draw_different_scenes():
    assert _targets("mocap-lab", 0) != _targets("warehouse", 0)


def test_one_room_at_one_seed_draws_the_same_scenes():
    assert _targets("office", 3) == _targets("office", 3)

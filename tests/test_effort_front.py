"""scripts/effort_front.py: its front is the set of points no other beats in both objectives."""

from harness import load_script


def test_the_front_keeps_exactly_the_points_no_other_beats_in_both():
    mod = load_script("effort_front")
    pt = lambda n, rms, peak: {"trial": n, "train": {"tracking": rms, "peak_input": peak}}  # noqa: E731
    pts = [pt(0, 0.1, 9e4), pt(1, 0.2, 5e4), pt(2, 0.2, 6e4), pt(3, 0.5, 1e4), pt(4, 0.6, 1e4), pt(5, 0.05, 2e5)]
    # 2 is beaten by 1 (same RMS, lower peak), 4 by 3; the others trade one objective for the other
    assert [p["trial"] for p in mod.front(pts)] == [5, 0, 1, 3]

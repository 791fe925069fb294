"""Lone 640x480 images over best effort arrive with the shipped Fast DDS profile.

Fewer images than the benchmark (``python -m trendid_ros.bench.delivery``: 1000 at 10 Hz,
figures in docs/RELIABILITY.md); the bound leaves room for a loaded 2-core machine, where
the subscriber may not take every image within its 100 ms before the next replaces it.
"""

from __future__ import annotations

import pytest

from trendid_ros.bench.delivery import measure

pytestmark = [pytest.mark.ros, pytest.mark.slow]

IMAGES = 100
MIN_FRACTION = 0.95
"""The target (>= 99 % of 1000) is the benchmark's; stock Fast DDS delivered 26 % here."""


def test_lone_images_arrive_with_the_profile() -> None:
    result = measure(IMAGES, 10.0, profile=True)
    print('delivery with the shipped profile:', result)
    assert result['publisher_rc'] == 0
    assert result['intact'] == result['received']
    assert float(result['fraction']) >= MIN_FRACTION  # type: ignore[arg-type]

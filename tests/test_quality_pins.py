"""Every builder's tree quality on fixed scenes against the pinned values (``tests/quality.py``):
SAH, references, nodes, depth and work per ray at widths 2, 4 and 8. A change that makes a tree
worse, or traversal do more work, fails here even when every hit stays right; a change that makes
them better updates the pins deliberately (``python tests/quality.py --update``)."""

from __future__ import annotations

import pytest
import quality


PINS = quality.read_pins()


@pytest.fixture(scope="module", params=quality.scene_names())
def scene(request):
    mesh = quality.load_scene(request.param)
    if mesh is None:
        pytest.skip(f"scene {request.param} not found (../shared/scenes is absent)")
    return request.param, mesh


@pytest.mark.parametrize("method", list(quality.configurations()))
def test_quality_is_as_pinned(method, scene):
    name, (v, f) = scene
    pinned = PINS.get(name, {}).get(method)
    assert pinned is not None, f"no pins for {name} / {method}: run python tests/quality.py --update --methods {method}"
    diffs = quality.differences(quality.measure(v, f, method), pinned)
    assert not diffs, f"{name} / {method} moved from its pins (update them deliberately if this is an " \
                      f"improvement): " + "; ".join(diffs)

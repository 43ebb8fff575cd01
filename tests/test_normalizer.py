"""The running normaliser: HER's clip((clip(x, ±200) − mean) / std, ±5), the input untouched."""

import torch

from torchrl_goalmap.modules.normalizer import GoalObsNormalizer, NormalizerSnapshot


def test_normalised_values_follow_the_formula_and_leave_the_input_alone():
    torch.manual_seed(0)
    normalizer = GoalObsNormalizer(6, 3)
    normalizer.update(torch.randn(500, 6) * 4 + 2, torch.randn(500, 3))
    snapshot = NormalizerSnapshot(normalizer)
    x = torch.randn(64, 6) * 30
    x[0, 0], x[1, 1] = 1e4, -1e4  # beyond the raw clip
    before = x.clone()
    part = normalizer.observation
    expected = ((x.clamp(-200, 200) - part.mean) / part.std).clamp(-5, 5)
    for out in (normalizer.observation(x), snapshot.observation(x)):
        assert torch.equal(out, expected)
        assert (out.abs() == 5).any() and (out.abs() < 5).any()
    assert torch.equal(x, before)

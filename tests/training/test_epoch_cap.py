"""`train.epochs` ending a run before `--max-steps` is said at the start, with the fix."""

from momworld.training.run import epoch_cap_warning


def test_epoch_cap_is_said_with_the_epochs_that_reach_the_steps():
    # the demo world: 2,040 samples, batch 16 -> 128 steps an epoch, 20 epochs = 2,560 steps
    line = epoch_cap_warning(4500, 20, 2040, 16)
    assert line is not None
    assert "ends this run at step 2,560 (20 epochs of 128 steps)" in line
    assert "--max-steps 4,500" in line and "--epochs 36 reaches it" in line  # 36 x 128 >= 4,500
    assert epoch_cap_warning(2560, 20, 2040, 16) is None  # exactly reached
    assert epoch_cap_warning(1500, 20, 2040, 16) is None
    assert epoch_cap_warning(None, 20, 2040, 16) is None  # no step limit: epochs rule
    # two processes halve the steps of an epoch
    assert "step 1,280" in epoch_cap_warning(2000, 20, 2040, 16, world=2)

"""Early stopping keeps the best epoch's weights and stops after ``patience`` epochs without an
improvement; the trajectory predictor seeds its weights without touching the global torch RNG."""

import numpy as np
import torch

from modeswitch.early_stopping import EarlyStopping
from modeswitch.trajectory import PredictorConfig, TrajectoryPredictor
from modeswitch.trajectory.synthetic import synthetic_dataset


def test_keeps_the_best_weights_and_stops_after_patience_epochs_without_improvement():
    layer = torch.nn.Linear(1, 1)
    stopper = EarlyStopping(patience=2, min_improvement=0.1)
    stops = []
    for epoch, loss in enumerate([1.0, 0.8, 0.75, 0.73, 0.5]):
        with torch.no_grad():
            layer.weight.fill_(epoch)
        stopper.update(epoch, loss, layer)
        stops.append(stopper.should_stop)
    # 0.75 and 0.73 are within 10 % of 0.8: two epochs without improvement
    assert stops == [False, False, False, True, False]
    assert (stopper.best_epoch, stopper.best_loss) == (4, 0.5)
    assert float(stopper.best_state["weight"]) == 4.0
    with torch.no_grad():
        layer.weight.fill_(9.0)
    assert float(stopper.best_state["weight"]) == 4.0  # a copy, not the live tensor


def test_without_an_improvement_the_initial_state_is_kept():
    stopper = EarlyStopping(patience=1, initial_state={"w": 1})
    assert not stopper.update(0, float("nan"), torch.nn.Linear(1, 1))
    assert stopper.should_stop and stopper.best_state == {"w": 1}


def test_predictor_weights_are_seeded_without_touching_the_global_torch_rng():
    data = synthetic_dataset(n_per_class=4, seed=3)
    config = PredictorConfig(arch="cnn", max_epochs=1, patience=1, seed=7)
    torch.manual_seed(0)
    expected_next = torch.rand(1)
    torch.manual_seed(0)
    a = TrajectoryPredictor(config).fit(data, progress=False)
    assert torch.equal(torch.rand(1), expected_next)
    torch.manual_seed(1)  # another global state: the same weights
    b = TrajectoryPredictor(config).fit(data, progress=False)
    for x, y in zip(a.net_.state_dict().values(), b.net_.state_dict().values(), strict=True):
        np.testing.assert_array_equal(x.numpy(), y.numpy())

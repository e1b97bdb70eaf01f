import json

import numpy as np
import torch

from manipforce_lite.model import FMTConfig, FMTPolicy, load_policy
from manipforce_lite.train import EMA, TrainSpec, lr_factor, train
from manipforce_lite.windowing import EpisodeArrays, Normalizer, WindowDataset, WindowSpec

SMALL = dict(image_px=16, lite_grid=2, d_model=32, n_heads=2, decoder_layers=1, decoder_heads=2, dropout=0.1)


def _dataset(seed=0, n_episodes=2):
    rng = np.random.default_rng(seed)
    episodes = []
    for e in range(n_episodes):
        t_img = np.arange(0.02, 1.0, 1 / 30)
        t_ft = np.arange(0.0, 1.0, 1 / 200)
        # Actions follow the F/T, so there is something to learn.
        ft = np.stack([np.sin(7 * t_ft + e)] * 6, axis=1)
        action = np.concatenate([np.sin(7 * t_img[:-1, None] + e) * [0.01, 0.0, 0.0],
                                 np.tile([1.0, 0, 0, 0, 1, 0], (len(t_img) - 1, 1)), np.full((len(t_img) - 1, 1), 0.04)], axis=1)
        images = {k: rng.integers(0, 255, (len(t_img), 16, 16, 3), dtype=np.uint8) for k in ("cam_wide", "cam_close")}
        episodes.append(EpisodeArrays(t_img, images, t_ft, ft, action, f"e{e}"))
    norm = Normalizer.fit(episodes)
    return WindowDataset(episodes, WindowSpec(), norm, image_px=16, train=True), norm


def _policy(norm):
    torch.manual_seed(0)
    return FMTPolicy(FMTConfig(**SMALL), norm)


def test_lr_schedule_and_ema():
    assert lr_factor(0, 10, 100) == 0.1 and lr_factor(9, 10, 100) == 1.0
    assert np.isclose(lr_factor(55, 10, 100), 0.5) and np.isclose(lr_factor(100, 10, 100), 0.0)
    model = torch.nn.Linear(2, 1)
    ema = EMA(model, power=0.75)
    assert ema.decay() == 0.0  # the first update copies the model
    with torch.no_grad():
        model.weight.fill_(1.0)
    ema.update(model)
    assert torch.equal(ema.model.weight, model.weight) and 0 < ema.decay() < 1


def test_training_reduces_the_loss_and_saves_a_policy(tmp_path):
    dataset, norm = _dataset()
    policy = _policy(norm)
    spec = TrainSpec(steps=60, batch_size=16, lr=1e-3, warmup_steps=5, val_every=20, checkpoint_every=20)
    history = train(policy, dataset, spec, tmp_path / "run", val_set=dataset, progress=False)
    assert len(history["loss"]) == 60 and len(history["val_loss"]) == 3
    assert np.mean(history["loss"][-10:]) < 0.7 * np.mean(history["loss"][:10])
    assert json.loads((tmp_path / "run" / "history.json").read_text())["step"][-1] == 59
    loaded = load_policy(tmp_path / "run" / "policy")
    assert loaded.config == policy.config


def test_resume_after_an_interruption_gives_the_same_weights(tmp_path):
    dataset, norm = _dataset()
    spec = TrainSpec(steps=12, batch_size=8, warmup_steps=2, checkpoint_every=4, val_every=100)
    straight = _policy(norm)
    train(straight, dataset, spec, tmp_path / "straight", progress=False)
    interrupted = _policy(norm)
    train(interrupted, dataset, spec, tmp_path / "resumed", progress=False, stop_after=5)  # stops mid-epoch
    assert not (tmp_path / "resumed" / "policy").exists()
    resumed = _policy(norm)
    history = train(resumed, dataset, spec, tmp_path / "resumed", progress=False)
    assert history["step"] == list(range(12))
    for (name, a), b in zip(straight.state_dict().items(), resumed.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-6), name

import json

import numpy as np
import pytest
import torch

from manipforce_lite.model import FMTConfig, FMTPolicy, load_policy
from manipforce_lite.train import EMA, TrainSpec, lr_factor, resolve_device, train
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
    assert lr_factor(0, 10, 100) == 0.1
    assert lr_factor(9, 10, 100) == 1.0
    assert np.isclose(lr_factor(55, 10, 100), 0.5)
    assert np.isclose(lr_factor(100, 10, 100), 0.0)
    model = torch.nn.Linear(2, 1)
    ema = EMA(model, power=0.75)
    assert ema.decay() == 0.0  # the first update copies the model
    with torch.no_grad():
        model.weight.fill_(1.0)
    ema.update(model)
    assert torch.equal(ema.model.weight, model.weight)
    assert 0 < ema.decay() < 1


def test_training_reduces_the_loss_and_saves_a_policy(tmp_path):
    dataset, norm = _dataset()
    policy = _policy(norm)
    spec = TrainSpec(steps=60, batch_size=16, lr=1e-3, warmup_steps=5, val_every=20, checkpoint_every=20)
    history = train(policy, dataset, spec, tmp_path / "run", val_set=dataset, progress=False)
    assert len(history["loss"]) == 60
    assert len(history["val_loss"]) == 3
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


def test_a_torn_last_checkpoint_resumes_from_the_previous_one(tmp_path):
    dataset, norm = _dataset()
    spec = TrainSpec(steps=12, batch_size=8, warmup_steps=2, checkpoint_every=4, val_every=100)
    straight = _policy(norm)
    train(straight, dataset, spec, tmp_path / "straight", progress=False)
    run = tmp_path / "torn"
    train(_policy(norm), dataset, spec, run, progress=False, stop_after=9)  # checkpoints at 4, 8 and 9
    last = run / "last.pt"
    last.write_bytes(last.read_bytes()[:1000])  # a copy cut short
    resumed = _policy(norm)
    with pytest.warns(UserWarning, match=rf"{last}: .*resuming from {run / 'previous.pt'}"):
        history = train(resumed, dataset, spec, run, progress=False)
    assert history["step"] == list(range(12))  # from step 8 on again: the same batches
    for (name, a), b in zip(straight.state_dict().items(), resumed.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-6), name
    assert torch.load(last, weights_only=True)["step"] == 12
    for path in (last, run / "previous.pt"):
        path.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=rf"no readable checkpoint: {last}: .*; {run / 'previous.pt'}: "):
        train(_policy(norm), dataset, spec, run, progress=False)


def test_a_checkpoint_from_other_settings_is_never_resumed(tmp_path):
    from manipforce_lite.train import checkpoint_key, run_key

    dataset, norm = _dataset()
    spec = TrainSpec(steps=3, batch_size=8, warmup_steps=1, val_every=100)
    policy = _policy(norm)
    train(policy, dataset, spec, tmp_path, progress=False, data_id="store-a")
    assert checkpoint_key(tmp_path) == run_key(policy, dataset, spec, "store-a")
    assert checkpoint_key(tmp_path / "nothing") is None
    for other_spec, data_id in ((TrainSpec(steps=4, batch_size=8, warmup_steps=1, val_every=100), "store-a"),
                                (spec, "store-b")):
        try:
            train(_policy(norm), dataset, other_spec, tmp_path, progress=False, data_id=data_id)
        except ValueError as error:
            assert "last.pt" in str(error)
            assert "other data or settings" in str(error)
        else:
            raise AssertionError("resumed a run made from other settings")
    again = train(_policy(norm), dataset, spec, tmp_path, progress=False, data_id="store-a")  # finished: nothing to do
    assert again["step"] == [0, 1, 2]


def test_rotation_deltas_are_scaled_to_the_denoising_range():
    """Per-frame rotation deltas are about 1e-3 from the identity; normalized, they span [-1, 1]
    like the positions, so a small denoising error is a small fraction of the demonstrated rate."""
    from manipforce_lite.geometry import encode_pose_delta, rotation_about_axis

    angles = np.linspace(-0.01, 0.01, 21)
    dR = rotation_about_axis(np.array([0.0, 0.0, 1.0]), angles)
    action = np.concatenate([encode_pose_delta(np.zeros((21, 3)), dR), np.full((21, 1), 0.04)], axis=1)
    episode = EpisodeArrays(np.arange(22) / 30, {}, np.arange(0, 0.75, 0.005), np.zeros((150, 6)), action)
    normalized = Normalizer.fit([episode]).normalize_action(action)
    varying = np.ptp(action, axis=0) > 1e-9
    assert varying[3:9].sum() >= 2  # a yaw changes sin (and, barely, cos) components
    assert np.allclose(normalized[:, varying].min(axis=0), -1)
    assert np.allclose(normalized[:, varying].max(axis=0), 1)
    assert np.allclose(Normalizer.fit([episode]).unnormalize_action(normalized), action)


def test_devices_resolve_to_what_this_machine_has():
    assert resolve_device("cpu") == "cpu"
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    for name in ("tpu", "cuda:x", "gpu:0"):
        with pytest.raises(ValueError, match=f"device '{name}': choose cpu, cuda, cuda:<n> or auto"):
            resolve_device(name)
    with pytest.raises(ValueError, match="device 'cuda:64': torch sees"):
        resolve_device("cuda:64")

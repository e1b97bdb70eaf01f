import numpy as np
import pytest
import torch

from manipforce_lite.model import FeatureWindowDataset, FMTConfig, FMTPolicy, copy_image_encoder, save_policy
from manipforce_lite.variants import load_episodes, train_variant
from manipforce_lite.windowing import Normalizer, WindowDataset

from test_cli import _training_store

SMALL = dict(image_px=32, lite_grid=2, d_model=32, n_heads=2, decoder_layers=1, decoder_heads=2, dropout=0.0)


def _policy(**overrides) -> FMTPolicy:
    torch.manual_seed(0)
    return FMTPolicy(FMTConfig(**{**SMALL, **overrides}), Normalizer(np.zeros(10), np.ones(10), np.zeros(6), np.ones(6)))


def _windows(tmp_path, policy, train):
    episodes = load_episodes(_training_store(tmp_path / "train.zarr", n_episodes=2, px=32))
    return WindowDataset(episodes, policy.config.window_spec(), Normalizer.fit(episodes), image_px=32, train=train)


def test_cached_features_are_the_frozen_encoders_and_give_the_same_tokens(tmp_path):
    policy = _policy(freeze_backbone=True).eval()
    windows = _windows(tmp_path, policy, train=False)
    cached = FeatureWindowDataset(windows, policy.image_encoder, n_shifted_copies=2)
    assert len(cached) == len(windows)
    assert cached.n_copies == 1  # validation: the frames as recorded only
    for i in (0, len(windows) // 2, len(windows) - 1):
        item, with_images = cached[i], windows[i]
        assert "cam_wide" not in item
        assert item["image_features"].shape == (2, 2, 4, 32)  # cameras, T_img, L, d
        for key in ("ft", "action", "action_is_pad"):
            assert torch.equal(item[key], with_images[key])
        images = {k: with_images[k][None] for k in ("cam_wide", "cam_close")}
        with torch.no_grad():
            from_images = policy.observation_tokens({**images, "ft": with_images["ft"][None]})
            from_cache = policy.observation_tokens({"image_features": item["image_features"][None],
                                                    "ft": item["ft"][None]})
        torch.testing.assert_close(from_cache, from_images, atol=3e-3, rtol=0)  # float16 features


def test_training_windows_draw_shifted_copies(tmp_path):
    policy = _policy(freeze_backbone=True)
    cached = FeatureWindowDataset(_windows(tmp_path, policy, train=True), policy.image_encoder, n_shifted_copies=3)
    assert cached.n_copies == 4
    features = cached.features["cam_wide"].float()
    assert all(not torch.allclose(features[0], features[k]) for k in (1, 2, 3))  # each copy shifted
    torch.manual_seed(0)
    drawn = {tuple(cached[0]["image_features"][0, 0, 0, :3].tolist()) for _ in range(20)}
    assert len(drawn) > 1  # windows take different copies
    assert cached.nbytes() == sum(t.numel() * 2 for t in cached.features.values())  # float16
    # A batch is its items, collated (the random copies aside).
    cached.windows.train = False
    batch = cached.batch([3, 0, 5])
    for key, value in torch.utils.data.default_collate([cached[3], cached[0], cached[5]]).items():
        assert torch.equal(batch[key], value), key


def test_features_stand_for_images_only_with_a_frozen_backbone(tmp_path):
    trained = _policy()
    with pytest.raises(ValueError, match="must be frozen"):
        FeatureWindowDataset(_windows(tmp_path, trained, train=False), trained.image_encoder)
    with pytest.raises(ValueError, match="only with a frozen backbone"):
        trained.observation_tokens({"image_features": torch.zeros(1, 2, 2, 4, 32), "ft": torch.zeros(1, 8, 6)})
    frozen = _policy(freeze_backbone=True)
    with pytest.raises(ValueError, match=r"the config expects \(B, 2, 2, 4, 32\)"):
        frozen.observation_tokens({"image_features": torch.zeros(1, 2, 2, 9, 32), "ft": torch.zeros(1, 8, 6)})
    with pytest.raises(ValueError, match="does not fit"):
        copy_image_encoder(frozen, _policy(lite_grid=1))


def test_a_variant_trains_on_a_frozen_encoder_of_another_policy(tmp_path):
    from manipforce_lite.train import TrainSpec

    store = _training_store(tmp_path / "train.zarr", n_episodes=3, px=32)
    source = _policy()
    save_policy(source, tmp_path / "rgb_policy")
    spec = TrainSpec(steps=3, batch_size=4, warmup_steps=1, val_every=2)
    policy, history = train_variant(store, "fmt", tmp_path / "run", spec, progress=False,
                                    image_encoder_from=tmp_path / "rgb_policy", n_shifted_copies=1, **SMALL)
    assert policy.config.freeze_backbone
    assert len(history["loss"]) == 3
    assert np.isfinite(history["val_loss"]).all()
    for name, value in source.image_encoder.state_dict().items():  # the encoder did not train
        assert torch.equal(policy.image_encoder.state_dict()[name], value), name
    assert policy.parameter_counts()["image_encoder"]["trainable"] == 0
    assert policy.parameter_counts()["fusion"]["trainable"] > 0
    # Another encoder is another run: it is not resumed from this one.
    other = _policy()
    with torch.no_grad():
        next(other.image_encoder.parameters()).add_(1.0)
    save_policy(other, tmp_path / "other_policy")
    with pytest.raises(ValueError, match="other data or settings"):
        train_variant(store, "fmt", tmp_path / "run", spec, progress=False, image_encoder_from=tmp_path / "other_policy",
                      n_shifted_copies=1, **SMALL)


def test_a_fine_tuned_variant_starts_from_another_policys_encoder_and_trains_it(tmp_path):
    from manipforce_lite.train import TrainSpec

    store = _training_store(tmp_path / "train.zarr", n_episodes=3, px=32)
    source = _policy()
    save_policy(source, tmp_path / "rgb_policy")
    spec = TrainSpec(steps=2, batch_size=4, warmup_steps=0, val_every=2)
    policy, _ = train_variant(store, "fmt", tmp_path / "run", spec, progress=False, image_encoder_from=tmp_path / "rgb_policy",
                              fine_tune_encoder=True, **SMALL)
    assert not policy.config.freeze_backbone
    assert policy.parameter_counts()["image_encoder"]["trainable"] > 0
    moved = [name for name, value in source.image_encoder.state_dict().items()
             if value.is_floating_point() and not torch.equal(policy.image_encoder.state_dict()[name], value)]
    assert moved  # it trained from there
    with pytest.raises(ValueError, match="fine_tune_encoder needs image_encoder_from"):
        train_variant(store, "fmt", tmp_path / "other", spec, progress=False, fine_tune_encoder=True, **SMALL)

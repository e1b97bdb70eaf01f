import json
from pathlib import Path

import numpy as np
import pytest
import torch

from manipforce_lite.model import FMTConfig, FMTPolicy
from manipforce_lite.model.encoders import Dinov2ImageEncoder, resample_patch_embedding
from manipforce_lite.model.fusion import resample_frequency_embedding
from manipforce_lite.windowing import Normalizer

NORM = Normalizer(np.zeros(10), np.ones(10), np.zeros(6), np.ones(6))
SMALL = dict(image_px=32, lite_grid=2, d_model=32, n_heads=2, decoder_layers=1, decoder_heads=2, dropout=0.0)


def _obs(config, batch=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = {k: torch.rand(batch, config.n_obs_frames, 3, config.image_px, config.image_px, generator=g)
           for k in ("cam_wide", "cam_close")}
    obs["ft"] = torch.randn(batch, config.n_ft, 6, generator=g)
    return obs


def _policy(**overrides):
    torch.manual_seed(0)
    return FMTPolicy(FMTConfig(**{**SMALL, **overrides}), NORM).eval()


def test_config_json_round_trip_and_presets():
    for name in ("lite", "paper"):
        config = FMTConfig.preset(name, ft_rate_hz=60)
        assert FMTConfig.from_json(config.to_json()) == config
        assert config.n_ft == 3
    paper = FMTConfig.preset("paper")
    assert (paper.n_image_tokens, paper.n_obs_tokens, paper.d_model) == (256, 1032, 768)
    assert [FMTConfig(ft_rate_hz=r).n_ft for r in (30, 60, 120, 200)] == [2, 3, 5, 8]
    with pytest.raises(ValueError, match="unknown FMTConfig fields"):
        FMTConfig.from_json('{"depth": 3}')
    with pytest.raises(ValueError, match="unknown preset"):
        FMTConfig.preset("huge")


def test_switches_change_the_token_set():
    full = _policy()
    obs = _obs(full.config)
    with torch.no_grad():
        assert full.observation_tokens(obs).shape == (2, full.config.n_obs_tokens, 32)
        rgb = _policy(use_ft=False)
        tokens = rgb.observation_tokens(obs)
        assert tokens.shape[1] == 2 * 4 * 2
        assert rgb.ft_encoder is None  # image tokens only
        # Without cross-attention the image tokens do not depend on F/T; with it they do.
        other = dict(obs, ft=obs["ft"] + 5.0)
        L_img = 2 * 4 * 2
        plain = _policy(use_cross_attention=False)
        assert torch.allclose(plain.observation_tokens(obs)[:, :L_img], plain.observation_tokens(other)[:, :L_img])
        assert not torch.allclose(full.observation_tokens(obs)[:, :L_img], full.observation_tokens(other)[:, :L_img])
        assert _policy(use_embeddings=False).fusion.embedding is None


def test_frequency_embedding_resampling():
    e = torch.arange(8.0)[:, None].repeat(1, 3)
    aligned = resample_frequency_embedding(e, 2, align_corners=True)
    assert torch.allclose(aligned[:, 0], torch.tensor([0.0, 7.0]))  # endpoints on the frame times
    official = resample_frequency_embedding(e, 2, align_corners=False)
    assert torch.allclose(official[:, 0], torch.tensor([1.5, 5.5]))


def test_a_longer_ft_window_adds_ft_tokens_and_keeps_the_frames_at_its_end():
    policy = _policy(ft_window_s=0.3)
    c = policy.config
    assert c.n_ft == 61
    assert c.n_obs_tokens == 2 * 4 * 2 + 61
    with torch.no_grad():
        assert policy.observation_tokens(_obs(c)).shape == (2, c.n_obs_tokens, 32)
        # The two frames get the frequency embedding of the window's last 8 samples (the 33 ms
        # they span), not of its whole 0.3 s.
        embedding = policy.fusion.embedding
        frames = embedding.image_embedding()[0, :, 0] - embedding.spatial[0, 0] - embedding.modality[0]
        expected = resample_frequency_embedding(embedding.frequency[-8:], 2, align_corners=True)
        torch.testing.assert_close(frames, expected)
        torch.testing.assert_close(frames[0], embedding.frequency[-8])


def test_ft_patches_make_one_token_of_each_run_of_samples():
    from manipforce_lite.model.encoders import FTEncoder

    policy = _policy(ft_window_s=0.5, ft_patch=4)
    c = policy.config
    assert (c.n_ft, c.n_ft_tokens, c.n_ft_frame_tokens) == (101, 26, 2)  # 101 samples padded to 104
    assert c.n_obs_tokens == 2 * 4 * 2 + 26
    assert policy.fusion.embedding.frequency.shape == (26, 32)
    ft = torch.randn(1, 101, 6, generator=torch.Generator().manual_seed(1))
    encoder = policy.ft_encoder
    with torch.no_grad():
        tokens = encoder(ft)
        assert tokens.shape == (1, 26, 32)
        # The padding repeats the first sample: the same as a window that held it three more times.
        torch.testing.assert_close(tokens, encoder(torch.cat([ft[:, :1].expand(-1, 3, -1), ft], dim=1)))
        # A sample reaches only its own token: sample 101 - 5 = 96 (padded index 99) is in token 24.
        bumped = ft.clone()
        bumped[0, 96] += 1.0
        changed = (encoder(bumped) - tokens).abs().amax(dim=-1)[0] > 0
        assert changed.nonzero().flatten().tolist() == [24]
        assert policy.observation_tokens(_obs(c)).shape == (2, c.n_obs_tokens, 32)
        assert policy.predict_action(_obs(c), generator=torch.Generator().manual_seed(0)).shape == (2, 8, 10)
    # One token per sample is the paper's encoder: the parameters of a policy saved before patches existed.
    assert [n for n, _ in FTEncoder(FMTConfig(**SMALL)).named_parameters()] == \
        ["conv.weight", "conv.bias", "norm.weight", "norm.bias", "residual.weight", "residual.bias"]
    assert FMTConfig(**SMALL).n_ft_tokens == FMTConfig(**SMALL).n_ft == 8
    with pytest.raises(ValueError, match="ft_patch must be at least 1"):
        FMTConfig(ft_patch=0)


def test_the_ft_padding_mask_hides_what_the_padded_samples_hold():
    masked, plain = _policy(mask_ft_padding=True), _policy()
    obs = _obs(masked.config)
    pad = torch.zeros(2, masked.config.n_ft, dtype=torch.bool)
    pad[0, :3] = True  # the window's oldest three slots of the first sample precede the stream
    other = dict(obs, ft=obs["ft"].clone())
    other["ft"][0, :3] += 7.0  # whatever a padded slot holds (a repeated first sample, a stale one)
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(2, 8, 10, generator=g)
    with torch.no_grad():
        same = masked.predict_action({**obs, "ft_is_pad": pad}, noise=noise)
        torch.testing.assert_close(same, masked.predict_action({**other, "ft_is_pad": pad}, noise=noise))
        # A padded slot reads as 0 after normalization, the training mean; the unpadded windows are untouched.
        zeroed = dict(obs, ft=obs["ft"].clone())
        zeroed["ft"][0, :3] = 0.0
        torch.testing.assert_close(masked.observation_tokens({**obs, "ft_is_pad": pad}),
                                   masked.observation_tokens({**zeroed, "ft_is_pad": pad}))
        torch.testing.assert_close(masked.observation_tokens({**obs, "ft_is_pad": torch.zeros_like(pad)}),
                                   plain.observation_tokens(obs))
        # Without the switch the padded values reach the action.
        assert not torch.allclose(plain.predict_action(obs, noise=noise), plain.predict_action(other, noise=noise))
        with pytest.raises(ValueError, match="ft_is_pad: the config masks F/T padding"):
            masked.predict_action(obs, noise=noise)
        with pytest.raises(ValueError, match=r"ft_is_pad: batch has shape \(2, 3\)"):
            masked.observation_tokens({**obs, "ft_is_pad": pad[:, :3]})


def test_the_sampling_cache_gives_what_a_fresh_call_gives_and_keeps_the_observations_keys():
    policy = _policy()
    g = torch.Generator().manual_seed(3)
    observation = torch.randn(2, policy.config.n_obs_tokens, 32, generator=g)
    x, t = torch.randn(2, 8, 10, generator=g), torch.tensor([5, 60])
    with torch.no_grad():
        cache = policy.head.prepare(observation)
        memory = [keys[:, :, 1:].clone() for keys, _ in cache]
        for step in (t, t + 1):  # two denoising steps through one cache
            torch.testing.assert_close(policy.head(x, step, cache=cache), policy.head(x, step, observation))
    assert all(torch.equal(keys[:, :, 1:], kept) for (keys, _), kept in zip(cache, memory))  # only slot 0 changes
    with torch.enable_grad():
        policy.head(x, t, observation).sum().backward()  # a fresh call builds a graph without in-place writes
    assert policy.head.out.weight.grad is not None


def test_gradient_reaches_every_trainable_parameter():
    policy = _policy().train()
    batch = _obs(policy.config, batch=3)
    batch["action"] = torch.randn(3, 8, 10)
    batch["action_is_pad"] = torch.zeros(3, 8, dtype=torch.bool)
    policy.compute_loss(batch).backward()
    missing = [n for n, p in policy.named_parameters() if p.requires_grad and (p.grad is None or not p.grad.abs().sum())]
    assert missing == []


def test_predict_action_is_in_real_units_and_seeded():
    norm = Normalizer(np.full(10, 0.5), np.full(10, 0.01), np.zeros(6), np.ones(6))
    torch.manual_seed(0)
    policy = FMTPolicy(FMTConfig(**SMALL), norm).eval()
    obs = _obs(policy.config, batch=1)
    a = policy.predict_action(obs, generator=torch.Generator().manual_seed(1))
    b = policy.predict_action(obs, generator=torch.Generator().manual_seed(1))
    assert a.shape == (1, 8, 10)
    assert torch.equal(a, b)
    assert ((a - 0.5).abs() <= 0.01 + 1e-6).all()  # clip_sample keeps [-1, 1], unnormalized to 0.5 +- 0.01


def test_bad_batches_name_both_sizes():
    policy = _policy()
    obs = _obs(policy.config)
    with pytest.raises(ValueError, match=r"ft: batch has shape \(2, 3, 6\), the config expects \(B, 8, 6\)"):
        policy.observation_tokens(dict(obs, ft=obs["ft"][:, :3]))
    with pytest.raises(ValueError, match=r"cam_wide: batch images are \(2, 2, 3, 16, 16\).*image_px=32"):
        policy.observation_tokens(dict(obs, cam_wide=obs["cam_wide"][..., :16, :16]))


@pytest.mark.parametrize("name, index, value", [("ft", (1, 4, 2), float("nan")), ("cam_close", (0, 1, 2, 3, 5), float("inf"))])
def test_predict_action_refuses_a_non_finite_input_by_name_and_index(name, index, value):
    policy = _policy()
    obs = _obs(policy.config)
    obs[name][index] = value
    with pytest.raises(ValueError, match=rf"{name}: {value} at index \({', '.join(map(str, index))}\) of a batch of shape"):
        policy.predict_action(obs)


def test_predict_action_refuses_pixels_and_casts_float64():
    policy = _policy()
    obs = _obs(policy.config)
    with pytest.raises(ValueError, match=r"cam_wide: torch.uint8 images; the policy takes floats in \[0, 1\]"):
        policy.predict_action(dict(obs, cam_wide=(obs["cam_wide"] * 255).to(torch.uint8)))
    with pytest.raises(ValueError, match=r"cam_close: values 0.00\d+ to 25\d(\.\d+)?; the policy takes images in \[0, 1\]"):
        policy.predict_action(dict(obs, cam_close=obs["cam_close"] * 255))
    # F/T from numpy (float64) is cast: the same chunk as the float32 input gives.
    a = policy.predict_action(obs, generator=torch.Generator().manual_seed(0))
    b = policy.predict_action(dict(obs, ft=obs["ft"].double()), generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, b)


def test_dinov2_weights_load_from_a_local_folder_with_resampled_patches(tmp_path):
    from transformers import Dinov2Config, Dinov2Model

    saved = Dinov2Model(Dinov2Config(image_size=28, patch_size=14, hidden_size=32, num_hidden_layers=1,
                                     num_attention_heads=2))
    saved.save_pretrained(tmp_path / "dino")
    config = FMTConfig(image_encoder="dinov2", image_px=32, patch_px=16, d_model=32, n_heads=2, decoder_heads=2,
                       freeze_backbone=True, dinov2_weights=str(tmp_path / "dino"))
    encoder = Dinov2ImageEncoder(config, Dinov2Config(image_size=32, patch_size=16, hidden_size=32,
                                                      num_hidden_layers=1, num_attention_heads=2))
    w_saved = saved.embeddings.patch_embeddings.projection.weight
    w = encoder.backbone.embeddings.patch_embeddings.projection.weight
    assert w.shape[-1] == 16
    assert torch.allclose(w, resample_patch_embedding(w_saved, 16))
    # A constant patch gives about the same response with the resampled kernel (area-scaled).
    ratio = w.sum(dim=(1, 2, 3)) / w_saved.sum(dim=(1, 2, 3))
    assert (ratio - 1).abs().median() < 0.1
    assert torch.equal(encoder.backbone.encoder.layer[0].mlp.fc1.weight, saved.encoder.layer[0].mlp.fc1.weight)
    tokens = encoder(torch.rand(2, 3, 32, 32))
    assert tokens.shape == (2, 4, 32)
    assert not any(p.requires_grad for p in encoder.backbone.parameters())
    # The same weights from a single .safetensors file (a checkpoint rather than a folder).
    from safetensors.torch import save_file

    save_file({k: v.contiguous() for k, v in saved.state_dict().items()}, str(tmp_path / "dino.safetensors"))
    from_file = Dinov2ImageEncoder(
        FMTConfig(**{**config.__dict__, "dinov2_weights": str(tmp_path / "dino.safetensors")}),
        Dinov2Config(image_size=32, patch_size=16, hidden_size=32, num_hidden_layers=1, num_attention_heads=2))
    assert torch.equal(from_file.backbone.embeddings.patch_embeddings.projection.weight, w)


def test_paper_preset_builds_and_runs_on_cpu():
    torch.manual_seed(0)
    policy = FMTPolicy(FMTConfig.preset("paper", decoder_layers=1), NORM).eval()
    counts = policy.parameter_counts()
    assert 85e6 < counts["image_encoder"]["frozen"] < 88e6  # DINOv2-B
    with torch.no_grad():
        tokens = policy.observation_tokens(_obs(policy.config, batch=1))
    assert tokens.shape == (1, 1032, 768)


def test_a_companded_policy_unnormalizes_as_its_normalizer_and_keeps_it_when_saved(tmp_path):
    import json

    from manipforce_lite.model import load_policy, save_policy
    from manipforce_lite.sim.rollout import demonstrated_widths

    norm = Normalizer(np.full(10, 0.1), np.full(10, 0.5), np.zeros(6), np.ones(6), action_center=np.full(10, 0.02),
                      action_half=np.full(10, 0.01), action_mu=20.0)
    torch.manual_seed(0)
    policy = FMTPolicy(FMTConfig(**SMALL), norm).eval()
    z = torch.linspace(-1, 1, 30, dtype=torch.float32).reshape(3, 10)
    np.testing.assert_allclose(policy.unnormalize_actions(z).numpy(), norm.unnormalize_action(z.double().numpy()),
                               rtol=1e-5, atol=1e-7)
    low, high = demonstrated_widths(policy)
    assert np.isclose(low, norm.unnormalize_action(np.full(10, -1.0))[9])
    assert high > low
    save_policy(policy, tmp_path / "ckpt")
    assert json.loads((tmp_path / "ckpt" / "normalizer.json").read_text())["action_mu"] == 20.0
    loaded = load_policy(tmp_path / "ckpt").eval()
    obs = _obs(policy.config, batch=1)
    a = policy.predict_action(obs, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, loaded.predict_action(obs, generator=torch.Generator().manual_seed(0)))
    # A policy saved before the compander existed (no such keys) loads as the linear map it was.
    stored = json.loads((tmp_path / "ckpt" / "normalizer.json").read_text())
    for key in ("action_center", "action_half", "action_mu"):
        stored.pop(key)
    (tmp_path / "ckpt" / "normalizer.json").write_text(json.dumps(stored))
    linear = load_policy(tmp_path / "ckpt").eval()
    assert float(linear.action_mu) == 0.0
    assert torch.allclose(linear.unnormalize_actions(z), z * linear.action_scale + linear.action_offset)


def test_save_and_load_round_trip(tmp_path):
    from manipforce_lite.model import load_policy, save_policy

    norm = Normalizer(np.full(10, 0.1), np.full(10, 2.0), np.arange(6.0), np.full(6, 3.0))
    torch.manual_seed(0)
    policy = FMTPolicy(FMTConfig(**SMALL, ft_rate_hz=60), norm).eval()
    save_policy(policy, tmp_path / "ckpt")
    save_policy(policy, tmp_path / "ckpt")  # overwriting keeps one complete checkpoint
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]
    loaded = load_policy(tmp_path / "ckpt").eval()
    assert loaded.config == policy.config
    assert loaded.config.n_ft == 3
    obs = _obs(policy.config, batch=1)
    a = policy.predict_action(obs, generator=torch.Generator().manual_seed(0))
    b = loaded.predict_action(obs, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, b)
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == ["config.json", "model.safetensors", "normalizer.json"]
    from safetensors.torch import load_file

    stored = load_file(tmp_path / "ckpt" / "model.safetensors")  # readable by any safetensors user
    assert torch.equal(stored["ft_std"], policy.ft_std)
    assert len(stored) <= len(policy.state_dict())
    # A folder of the kit's earlier format (weights.pt) loads the same policy.
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    for name in ("config.json", "normalizer.json"):
        (legacy / name).write_bytes((tmp_path / "ckpt" / name).read_bytes())
    torch.save(policy.state_dict(), legacy / "weights.pt")
    c = load_policy(legacy).eval().predict_action(obs, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, c)
    with pytest.raises(FileNotFoundError, match="no model.safetensors"):
        load_policy(_without_weights(tmp_path))


def test_a_damaged_policy_folder_is_refused_naming_the_file(tmp_path):
    import os
    import shutil

    from manipforce_lite.model import load_policy, save_policy

    previous = os.umask(0o022)
    try:
        save_policy(_policy(), tmp_path / "ok")
    finally:
        os.umask(previous)
    ok = tmp_path / "ok"
    # Another user may read it, as the umask says (mkdtemp alone makes the folder 0700).
    assert (ok.stat().st_mode & 0o777, (ok / "model.safetensors").stat().st_mode & 0o777) == (0o755, 0o644)
    assert len(json.loads((ok / "config.json").read_text())["weights_sha256"]) == 64

    def damaged(name, change):
        folder = tmp_path / name
        shutil.copytree(ok, folder)
        change(folder)
        return folder

    def flip(folder):
        data = bytearray((folder / "model.safetensors").read_bytes())
        data[-5] ^= 0x01  # one bit of one weight
        (folder / "model.safetensors").write_bytes(bytes(data))

    def cut(folder):
        data = (folder / "model.safetensors").read_bytes()
        (folder / "model.safetensors").write_bytes(data[:len(data) // 2])
        config = json.loads((folder / "config.json").read_text())
        del config["weights_sha256"]  # as a folder saved before the digest existed
        (folder / "config.json").write_text(json.dumps(config))

    cases = [("flipped", flip, r"flipped/model.safetensors: sha256 .* is not the .* that .*config.json holds"),
             ("cut", cut, r"cut/model.safetensors: cannot load the weights"),
             ("config", lambda f: (f / "config.json").write_text("{not json"), r"config/config.json: not a policy's config"),
             ("fields", lambda f: (f / "config.json").write_text('{"d_model": 32, "colour": 1}'),
              r"fields/config.json: not a policy's config \(unknown FMTConfig fields \['colour'\]\)"),
             ("normalizer", lambda f: (f / "normalizer.json").write_text("[]"),
              r"normalizer/normalizer.json: not a policy's normalizer")]
    for name, change, message in cases:
        with pytest.raises(ValueError, match=message):
            load_policy(damaged(name, change))
    assert torch.equal(load_policy(ok).head.out.weight, _policy().head.out.weight)


def _without_weights(tmp_path):
    folder = tmp_path / "empty"
    folder.mkdir()
    for name in ("config.json", "normalizer.json"):
        (folder / name).write_bytes((tmp_path / "ckpt" / name).read_bytes())
    return folder


def test_rgb_proprio_reads_the_tracked_pose_in_real_units(tmp_path):
    """The rgb_proprio baseline: RGB tokens plus one token per frame from the tracked pose, which
    it normalizes with the normalizer's pose statistics; saved and loaded with them."""
    from manipforce_lite.model import load_policy, save_policy

    norm = Normalizer(np.zeros(10), np.ones(10), np.zeros(6), np.ones(6), np.full(9, 0.3), np.full(9, 0.01))
    torch.manual_seed(0)
    policy = FMTPolicy(FMTConfig(**SMALL, use_ft=False, use_proprio=True), norm).eval()
    assert policy.config.n_obs_tokens == 2 * 4 * 2 + 2
    obs = _obs(policy.config)
    del obs["ft"]
    with pytest.raises(ValueError, match="pose: batch has shape None"):
        policy.observation_tokens(obs)
    obs["pose"] = torch.full((2, 2, 9), 0.3)
    with torch.no_grad():
        tokens = policy.observation_tokens(dict(obs, pose=(obs["pose"] - 0.3) / 0.01))
        assert tokens.shape == (2, policy.config.n_obs_tokens, 32)
        moved = policy.observation_tokens(dict(obs, pose=torch.ones(2, 2, 9)))
        assert not torch.allclose(tokens[:, -2:], moved[:, -2:])
        a = policy.predict_action(obs, generator=torch.Generator().manual_seed(1))
    save_policy(policy, tmp_path / "p")
    loaded = load_policy(tmp_path / "p").eval()
    assert torch.equal(loaded.pose_mean, policy.pose_mean)
    assert torch.equal(loaded.pose_std, policy.pose_std)
    with torch.no_grad():
        assert torch.allclose(loaded.predict_action(obs, generator=torch.Generator().manual_seed(1)), a)
    # A policy without the pose keeps the old buffers only (earlier checkpoints load unchanged).
    assert not hasattr(_policy(), "pose_mean")


def test_the_ft_filter_switch_reaches_the_windows_the_model_takes():
    decimated = FMTConfig(ft_rate_hz=30.0, ft_antialias=False)
    assert FMTConfig(ft_rate_hz=30.0).window_spec().antialias
    assert not decimated.window_spec().antialias
    assert FMTConfig.from_json(decimated.to_json()) == decimated
    legacy = {k: v for k, v in json.loads(FMTConfig().to_json()).items() if k != "ft_antialias"}
    assert FMTConfig.from_json(json.dumps(legacy)).ft_antialias  # saved before the switch existed


def test_the_extending_guides_switch_check_holds():
    text = (Path(__file__).parents[1] / "docs" / "extending.md").read_text()
    section = text.split("## An ablation switch\n", 1)[1].split("\n## ", 1)[0]
    blocks = [block.split("\n```", 1)[0] for block in section.split("```python\n")[1:]]
    assert len(blocks) == 1
    namespace: dict = {}
    exec(blocks[0], namespace)
    assert namespace["apart"][True] > 1e-6


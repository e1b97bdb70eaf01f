import numpy as np
import pytest

from manipforce_lite.config import get_profile
from manipforce_lite.recording import RecordingStore
from manipforce_lite.runner import profile_model
from manipforce_lite.variants import VARIANTS, load_episodes, model_overrides, train_variant, variant_config

from test_cli import _training_store


def test_variants_are_the_papers_switches():
    assert variant_config("fmt").use_ft
    assert variant_config("fmt").ft_rate_hz == 200
    assert not variant_config("rgb_only").use_ft
    assert not variant_config("no_embeddings").use_embeddings
    assert not variant_config("no_cross_attention").use_cross_attention
    assert [variant_config(f"ft_{r}hz").n_ft for r in (30, 60, 120)] == [2, 3, 5]
    assert variant_config("fmt", d_model=64).d_model == 64
    assert set(VARIANTS) >= {"fmt", "rgb_only", "no_embeddings", "no_cross_attention"}
    with pytest.raises(ValueError, match="unknown variant 'rgb'"):
        variant_config("rgb")


def test_action_sources(tmp_path):
    store = _training_store(tmp_path / "train.zarr", n_episodes=1)
    tracked, commanded = load_episodes(store, "tracked")[0], load_episodes(store, "commanded")[0]
    assert np.allclose(commanded.action, 1.5 * tracked.action)  # the test store's target_action
    with pytest.raises(ValueError, match="actions must be one of"):
        load_episodes(store, "target")


def test_profile_model_matches_the_recorded_images():
    for name in ("smoke", "quick", "full"):
        profile = get_profile(name)
        config = variant_config("fmt", **profile_model(profile))
        assert config.image_px == profile.demos.wrist_px
        assert config.n_image_tokens == (config.image_px // 16) ** 2


def test_profile_model_takes_the_task_s_ft_window():
    """A task whose demonstrator answers its event over longer than the paper's 33 ms trains its
    policies with a window that holds the event through the whole answer."""
    from manipforce_lite.sim.tasks.open_lid import OpenLidExpert

    quick = get_profile("quick")
    assert "ft_window_s" not in profile_model(quick)
    assert "ft_window_s" not in profile_model(quick, "gear_assembly")
    lid = variant_config("ft_30hz", **profile_model(quick, "open_lid"))
    assert lid.ft_window_s == 0.5 >= OpenLidExpert.answer_latency_s
    assert lid.n_ft == 16  # round(30 x 0.5) + 1
    assert variant_config("fmt", **profile_model(quick, "open_lid")).n_ft == 101
    with pytest.raises(ValueError, match="unknown task 'lid'"):
        profile_model(quick, "lid")
    # The window reaches the model as data: the model's overrides need no simulated task.
    assert model_overrides(64, 0.5) == profile_model(quick, "open_lid")
    assert model_overrides(64) == profile_model(quick)


def test_the_model_and_its_training_never_import_the_simulator():
    import subprocess
    import sys

    code = ("import sys; import manipforce_lite.variants, manipforce_lite.train, manipforce_lite.model; "
            "from manipforce_lite.variants import model_overrides, variant_config; "
            "variant_config('fmt', **model_overrides(64, 0.5)); "
            "print(sorted(m for m in sys.modules if m == 'mujoco' or m.startswith('manipforce_lite.sim')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_train_variant_resumes_or_starts_fresh(tmp_path):
    from manipforce_lite.train import TrainSpec

    store = _training_store(tmp_path / "train.zarr")
    spec = TrainSpec(steps=2, batch_size=4, warmup_steps=1, val_every=100)
    small = dict(d_model=32, n_heads=2, decoder_layers=1, decoder_heads=2, lite_grid=2)
    policy, history = train_variant(store, "rgb_only", tmp_path / "run", spec, progress=False, **small)
    assert not policy.config.use_ft
    assert len(history["loss"]) == 2
    with pytest.raises(ValueError, match="other data or settings"):
        train_variant(store, "rgb_only", tmp_path / "run", spec, actions="tracked", progress=False, **small)
    _, history = train_variant(store, "rgb_only", tmp_path / "run", spec, actions="tracked", fresh_if_changed=True,
                               progress=False, **small)
    assert len(history["loss"]) == 2
    assert RecordingStore.open(tmp_path / "train.zarr").fingerprint() == store.fingerprint()


def test_event_windows_weight_training_and_key_the_run(tmp_path):
    from manipforce_lite.train import TrainSpec

    spec = TrainSpec(steps=2, batch_size=4, warmup_steps=1, val_every=100)
    small = dict(d_model=32, n_heads=2, decoder_layers=1, decoder_heads=2, lite_grid=2, progress=False)
    events = {"events": {"event_s": 0.4}, "phases": [("press", 0.0), ("ease", 0.5), ("release", 0.6)]}
    store = _training_store(tmp_path / "train.zarr", meta=events)
    _, history = train_variant(store, "fmt", tmp_path / "run", spec, event_repeats=3, event_lead_s=0.2, **small)
    assert len(history["loss"]) == 2
    # The weighting is part of what a run was trained on: the same folder without it is another run.
    with pytest.raises(ValueError, match="other data or settings"):
        train_variant(store, "fmt", tmp_path / "run", spec, **small)
    no_events = _training_store(tmp_path / "plain.zarr")
    with pytest.raises(ValueError, match="no window of .* lies in an event span"):
        train_variant(no_events, "fmt", tmp_path / "plain", spec, event_repeats=3, **small)


def test_the_extending_guides_variant_trains_and_enters_a_grid(tmp_path, monkeypatch):
    from pathlib import Path

    from manipforce_lite.grid import GridSpec
    from manipforce_lite.train import TrainSpec

    monkeypatch.setitem(VARIANTS, "ft_60hz_no_embeddings", None)  # the guide's entry is undone after the test
    text = (Path(__file__).parents[1] / "docs" / "extending.md").read_text()
    section = text.split("## A policy variant\n", 1)[1].split("\n## ", 1)[0]
    for block in section.split("```python\n")[1:]:
        exec(block.split("\n```", 1)[0], {})
    store = _training_store(tmp_path / "train.zarr")
    small = dict(d_model=32, n_heads=2, decoder_layers=1, decoder_heads=2, lite_grid=2)
    policy, history = train_variant(store, "ft_60hz_no_embeddings", tmp_path / "run",
                                    TrainSpec(steps=2, batch_size=4, warmup_steps=1, val_every=100), progress=False,
                                    **small)
    assert policy.config.n_ft == 3
    assert not policy.config.use_embeddings
    assert len(history["loss"]) == 2
    grid = GridSpec(tasks=("gear_assembly",), ablation_tasks=("gear_assembly",), ablations=("ft_60hz_no_embeddings",))
    assert "ft_60hz_no_embeddings" in grid.variants("gear_assembly")


def test_image_size_overrides():
    from manipforce_lite.variants import image_size_overrides

    assert image_size_overrides(64) == {"image_px": 64, "lite_grid": 4}
    assert image_size_overrides(256, "paper") == {"image_px": 256}  # DINOv2's grid comes from its patches
    assert variant_config("fmt", **image_size_overrides(96)).n_image_tokens == 36




def test_anchored_actions_train_a_policy_that_says_so(tmp_path):
    from manipforce_lite.model import load_policy
    from manipforce_lite.train import TrainSpec

    store = _training_store(tmp_path / "train.zarr")
    spec = TrainSpec(steps=2, batch_size=4, warmup_steps=1, val_every=100)
    small = dict(d_model=32, n_heads=2, decoder_layers=1, decoder_heads=2, lite_grid=2)
    policy, _ = train_variant(store, "fmt", tmp_path / "run", spec, actions="anchored", progress=False, **small)
    assert policy.config.action_frame == "anchored"
    assert load_policy(tmp_path / "run" / "policy").config.action_frame == "anchored"
    # The test store's commanded TCP holds 1 mm ahead of a tool that stays put: every anchored row is that lead.
    assert float(policy.action_offset[2]) == pytest.approx(-0.001) and float(policy.action_scale[2]) == 0.0
    plain, _ = train_variant(store, "fmt", tmp_path / "plain", spec, progress=False, **small)
    assert plain.config.action_frame == "delta"
    episodes = load_episodes(store, "anchored")
    assert episodes[0].target is not None and load_episodes(store)[0].target is None

"""The Frequency-Aware Multimodal Transformer (FMT) and its diffusion policy.

config.py (FMTConfig: presets and ablation switches), encoders.py (image and F/T tokenizers),
fusion.py (embeddings and bi-directional cross-attention), head.py (transformer diffusion head),
policy.py (FMTPolicy: compute_loss, predict_action), feature_cache.py (a frozen backbone's
features of a store, computed once for training).
"""

from .config import FMTConfig
from .feature_cache import FeatureWindowDataset
from .policy import FMTPolicy, copy_image_encoder, load_policy, save_policy

__all__ = ["FMTConfig", "FMTPolicy", "save_policy", "load_policy", "copy_image_encoder", "FeatureWindowDataset"]

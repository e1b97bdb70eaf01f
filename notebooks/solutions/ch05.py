"""Notebook 05, exercise 1: the observation's token count."""


def n_tokens(config) -> int:
    """Observation tokens of an FMTConfig: L image tokens per camera and frame, T_ft F/T tokens
    (with ``use_ft``) and one pose token per frame (with ``use_proprio``); cross-attention and
    the embeddings change the tokens' values, not their number."""
    images = config.n_cameras * config.n_obs_frames * config.n_image_tokens
    return images + (config.n_ft if config.use_ft else 0) + (config.n_obs_frames if config.use_proprio else 0)

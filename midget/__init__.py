"""MIDGET live: real-time music-to-dance (VQ-VAE + cross-conditional GPT)."""

__version__ = "0.1.0"

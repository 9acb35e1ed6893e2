"""Segmenter backends: masks from projected 3D boxes; Mask2Former through Hugging Face transformers."""

"""3D detection, V2I late fusion and evaluation."""

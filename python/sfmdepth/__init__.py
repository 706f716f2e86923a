"""sfmdepth: self-supervised monocular depth from video (Luo 2019)."""

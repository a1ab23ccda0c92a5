"""Pure geometry: camera model, rotations, similarity alignment."""

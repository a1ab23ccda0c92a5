"""Files in and out: images, intrinsics, NOCS files, JSON, safe pickles, results, outputs."""

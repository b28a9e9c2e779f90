"""Training and export of crackfill's crack segmentation network (needs torch: the ``train`` extra)."""

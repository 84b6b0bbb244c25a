"""Optional integrations with training frameworks; each imports its framework lazily.

``longtail_contrast.integrations.lightning``: `LongTailCallback` for PyTorch Lightning
(``pip install 'longtail-contrast[lightning]'``).
"""

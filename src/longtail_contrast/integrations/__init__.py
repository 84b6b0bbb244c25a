"""Optional integrations with training frameworks; each imports its framework lazily.

``longtail_contrast.integrations.lightning``: `LongTailCallback` for PyTorch Lightning
(``pip install 'longtail-contrast[lightning]'``).
``longtail_contrast.integrations.hivt`` and ``.qcnet``: the views of their inputs and HiVT's
fused decoder; ``longtail_contrast.integrations.pretrained``: `load_pretrained`, to start SAIL
from a checkpoint of the unmodified predictor.
"""

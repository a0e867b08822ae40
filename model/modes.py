"""The modes fxh-train and fxh-predict offer, by name. Torch-free: the command line offers them as
choices before it imports the model.

Alignment (how encoder frames become output frames; FaceXHuBERT.features has the algorithms):
``fxh`` pads the audio so that T frames' samples give exactly T frames centred on them; ``upstream``
is the authors' code: no padding, the odd encoder frame dropped. Audio context (what the encoder
hears in training): ``aligned`` the scan's own floor(T·16000/fps) samples; ``full`` the whole
recording, as upstream encodes the whole ``_cut.wav``, the features cropped to the scan's T frames.
Precision (fxh-train --precision): fp32, or autocast to bf16 or fp16 (fp16 with a gradient scaler).
Checkpoint pointers: ``best`` (lowest validation loss) and ``last`` (the final epoch saved).
Device ``auto``: cuda, then mps, then the CPU. The frozen front end's cache: at most 4 GiB by default.
"""

FXH, UPSTREAM = "fxh", "upstream"
ALIGNMENTS = (FXH, UPSTREAM)
ALIGNED, FULL = "aligned", "full"
AUDIO_CONTEXTS = (ALIGNED, FULL)
FP32, BF16, FP16 = "fp32", "bf16", "fp16"
PRECISIONS = (FP32, BF16, FP16)
LAST, BEST = "last", "best"
POINTERS = (BEST, LAST)
AUTO_DEVICE = "auto"  # fxh_model.device.pick_device
FRONT_END_CACHE_BYTES = 4 * 2**30  # the front-end cache's default bound (``FaceXHuBERT.cache_front_end``)

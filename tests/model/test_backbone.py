import numpy as np

from magvla_model.backbones import build_backbone
from magvla_model.config import BackboneConfig


def test_hidden_states_and_mask_shapes_with_left_padded_prompts() -> None:
    bb = build_backbone(BackboneConfig(image_size=56))
    frames = np.zeros((2, 4, 80, 100, 3), np.uint8)
    hidden, mask = bb(frames, ["short", "a much longer prompt than the other one"])
    assert hidden.shape[0] == 2 and hidden.shape[2] == bb.hidden_size and mask.shape == hidden.shape[:2]
    image_tokens = 4 * (56 // 28) ** 2
    assert int(mask[1].sum()) == hidden.shape[1]  # the longest prompt has no padding
    assert int(mask[0].sum()) < hidden.shape[1] and not bool(mask[0, 0])  # padding on the left
    assert int(mask[0].sum()) > image_tokens


def test_lora_goes_into_the_language_model_only() -> None:
    bb = build_backbone(BackboneConfig())
    lora = [n for n, _ in bb.named_parameters() if "lora_" in n]
    assert lora and all("language_model" in n for n in lora)
    assert not any("visual" in n for n in lora)
    trainable = [n for n, p in bb.named_parameters() if p.requires_grad]
    assert set(trainable) == set(lora)  # the base weights and the vision tower are frozen


def test_without_lora_everything_is_frozen() -> None:
    bb = build_backbone(BackboneConfig(lora=None))
    assert not any(p.requires_grad for p in bb.parameters())

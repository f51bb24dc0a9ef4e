"""magvla model side: the Mag-VLA policy (backbones with LoRA, phase head, action heads), training, metrics."""

"""The tiny backbones' shared parts (backbones/tiny.py): an offline tokenizer, small configs, a saved processor."""

from pathlib import Path

from magvla_model.backbones.tiny import SavedProcessor, byte_tokenizer, tiny_text_config, tiny_vision_config


def test_the_byte_tokenizer_round_trips_text_and_keeps_the_specials_whole() -> None:
    tok = byte_tokenizer(["<pad>", "<image>"])
    ids = tok("move the cargo µm", add_special_tokens=False)["input_ids"]
    assert tok.decode(ids) == "move the cargo µm" and all(i < 256 for i in ids)  # bytes, no merges
    assert tok("<image>", add_special_tokens=False)["input_ids"] == [tok.convert_tokens_to_ids("<image>")]


def test_the_tiny_configs_are_small() -> None:
    text = tiny_text_config(300, sliding_window=64)
    assert text["vocab_size"] == 300 and text["sliding_window"] == 64 and text["hidden_size"] == 64
    assert tiny_vision_config(112)["image_size"] == 112


def test_a_saved_processor_writes_both_parts(tmp_path: Path) -> None:
    from transformers import Gemma3ImageProcessor

    SavedProcessor(byte_tokenizer(["<pad>"]), Gemma3ImageProcessor()).save_pretrained(str(tmp_path))
    assert (tmp_path / "tokenizer_config.json").is_file() and (tmp_path / "preprocessor_config.json").is_file()

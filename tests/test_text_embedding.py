"""The embedded plugins' sentence embeddings: the shipped table of the initial vocabulary and the room types
is the bundled model's own encoding, a run of those texts never loads the model, and any other text is
encoded alone (its embedding does not depend on what it was asked with)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from msgnav_plugins import _text_embedding
from msgnav_plugins._text_embedding import bundled_texts, embed, encode_each, read_table

from msgnav_replay.config import PerceptionConfig
from msgnav_replay.perception import initial_vocabulary


@pytest.mark.slow  # loads the model; the only check of the shipped table: CI runs it after the suite
def test_the_shipped_table_is_the_models_encoding_of_the_vocabulary_and_the_room_types():
    texts, vectors = read_table()
    assert texts == sorted({*initial_vocabulary(), *PerceptionConfig().room_types})
    assert texts == bundled_texts() and vectors.shape == (len(texts), 384) and vectors.dtype == np.float32
    np.testing.assert_allclose(vectors, encode_each(texts), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), 1.0, atol=1e-5)


def test_recognising_rooms_from_vocabulary_categories_never_loads_the_model():
    script = """
import sys
import numpy as np
from msgnav_replay.perception import Detection, RoomRecogniser, initial_vocabulary
from msgnav_plugins import _text_embedding
mask = np.ones((4, 4), bool)
recognise = RoomRecogniser(("bathroom", "kitchen"), margin=0.0)
room = recognise([Detection(mask=mask, category=c, confidence=1.0) for c in ("toilet", "sink")])
print(room, _text_embedding._model is None, "sentence_transformers" in sys.modules)
"""
    output = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert output.stdout.split() == ["bathroom", "True", "False"]


@pytest.mark.slow  # loads the model, as the only test of a text outside the table: CI runs it
def test_a_text_outside_the_table_is_encoded_alone_and_kept_for_the_process():
    texts, vectors = read_table()
    new_texts = ["a small red enamel mug", "the long low bookshelf beside the window in the study"]
    new_vectors = embed(new_texts)
    assert set(new_texts) <= set(_text_embedding._embeddings)
    for text, vector in zip(new_texts, new_vectors, strict=True):
        np.testing.assert_array_equal(vector, encode_each([text])[0])
    mixed = embed(["kitchen", new_texts[0]])
    np.testing.assert_array_equal(mixed, np.stack([vectors[texts.index("kitchen")], new_vectors[0]]))
    stored = _text_embedding._embedding_store().get(_text_embedding.store_key(new_texts[0]))
    np.testing.assert_array_equal(np.frombuffer(stored, np.float32), new_vectors[0])  # kept for the next


def test_a_text_encoded_by_an_earlier_process_is_read_from_the_store_without_the_model(tmp_path):
    # One process stores a vector for a text outside the table under $MSGNAV_CACHE_DIR/embeddings (a
    # stand-in: 0, 1, ..., 383); a new process embeds the text from there and never loads the model.
    text = "a stand-in text no process encodes"
    store = "from msgnav_plugins import _text_embedding as e\nimport numpy as np\nimport sys\n"
    written = (
        store + f"e._embedding_store().set(e.store_key({text!r}), np.arange(384, dtype=np.float32).tobytes())"
    )
    read = store + f"v = e.embed([{text!r}])[0]\nprint(v.sum(), e._model is None, 'torch' in sys.modules)"
    env = {**os.environ, "MSGNAV_CACHE_DIR": str(tmp_path)}
    subprocess.run([sys.executable, "-c", written], check=True, env=env)
    done = subprocess.run([sys.executable, "-c", read], capture_output=True, text=True, check=True, env=env)
    assert done.stdout.split() == [str(np.float32(383 * 384 / 2)), "True", "False"]  # sum of 0..383

"""The openai annotator's image encoding: one encode per distinct frame, PNG or JPEG, off the event loop."""

import asyncio
import base64
import io
import threading

import numpy as np
import pytest
from PIL import Image

from sensei.errors import ConfigError
from sensei.labeling import openai_annotator
from sensei.labeling.openai_annotator import ImageEncoder, image_data_url, to_openai_messages
from sensei.labeling.prompts import Message


def decode(url: str) -> tuple[str, np.ndarray]:
    header, data = url.split(",", 1)
    return header, np.asarray(Image.open(io.BytesIO(base64.b64decode(data))).convert("RGB"))


def frames(n: int, size: int = 32) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for _ in range(n)]


def test_png_is_lossless_and_jpeg_is_smaller_and_close():
    image = np.kron(frames(1, 8)[0], np.ones((8, 8, 1), np.uint8))  # 64x64 of flat 8x8 tiles
    png_header, png = decode(image_data_url(image, "png"))
    jpeg_url = image_data_url(image, "jpeg", quality=90)
    jpeg_header, jpeg = decode(jpeg_url)
    assert png_header == "data:image/png;base64" and jpeg_header == "data:image/jpeg;base64"
    assert np.array_equal(png, image)
    assert not np.array_equal(jpeg, image) and np.abs(jpeg.astype(int) - image).mean() < 12
    with pytest.raises(ConfigError, match="image_format"):
        image_data_url(image, "gif")


def test_each_distinct_frame_is_encoded_once_and_off_the_event_loop(monkeypatch):
    threads = []
    real = openai_annotator.image_data_url

    def recording(image, image_format, quality):
        threads.append(threading.current_thread())
        return real(image, image_format, quality)

    monkeypatch.setattr(openai_annotator, "image_data_url", recording)
    a, b = frames(2)
    encoder = ImageEncoder("png", workers=2)
    conversation = [Message("user", ["context", a]), Message("assistant", ["an answer"]),
                    Message("user", ["which?", a.copy(), b])]

    async def build():
        first = await to_openai_messages(conversation, "low", encoder)
        second = await to_openai_messages(conversation, "low", encoder)
        return first, second, threading.current_thread()

    first, second, loop_thread = asyncio.run(build())
    encoder.close()
    assert first == second
    assert encoder.encoded == 2 and len(threads) == 2  # a (twice, and a copy of it) and b
    assert all(thread is not loop_thread for thread in threads)
    urls = [part["image_url"]["url"] for message in first if message["role"] == "user"
            for part in message["content"] if part["type"] == "image_url"]
    assert urls[0] == urls[1] != urls[2]
    assert np.array_equal(decode(urls[2])[1], b)
    assert first[1] == {"role": "assistant", "content": "an answer"}


def test_cache_is_bounded():
    encoder = ImageEncoder("png", cache_mb=2 * 4200 / 2**20)  # room for about two 32x32 noise frames
    images = frames(5)
    for image in images:
        encoder.url(image)
    encoder.url(images[0])  # evicted long ago: encoded again
    encoder.close()
    assert encoder.encoded == 6
    assert len(encoder._cache) <= 2
    with pytest.raises(ConfigError, match="jpeg_quality"):
        ImageEncoder("jpeg", quality=0)

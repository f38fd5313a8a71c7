import numpy as np

from tiltmap.png import add_legend, draw_text, encode_png, read_png, write_png


def test_png_round_trip(tmp_path):
    rgb = np.random.default_rng(1).integers(0, 255, (37, 53, 3), dtype=np.uint8)
    write_png(tmp_path / "a.png", rgb)
    assert np.array_equal(read_png(tmp_path / "a.png"), rgb)
    grey = rgb[:, :, 0].copy()
    write_png(tmp_path / "g.png", grey)
    assert np.array_equal(read_png(tmp_path / "g.png"), grey)
    assert encode_png(grey)[:8] == b"\x89PNG\r\n\x1a\n"


def test_legend_draws_swatches_and_text():
    img = np.full((20, 200, 3), 255, dtype=np.uint8)
    out = add_legend(img, [("free", (0, 200, 0)), ("obstacle", (200, 0, 0))])
    assert out.shape[0] > img.shape[0]
    assert np.any(np.all(out == (0, 200, 0), axis=2)) and np.any(np.all(out == (200, 0, 0), axis=2))
    canvas = np.full((20, 100, 3), 255, dtype=np.uint8)
    draw_text(canvas, 1, 1, "AB1", (0, 0, 0))
    assert (canvas == 0).all(axis=2).sum() > 20

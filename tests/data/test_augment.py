import colorsys

import numpy as np
import pytest

from pymeshpose.data.augment import (
    _POINT_OPS,
    AUGMENT_RECIPES,
    Augment,
    StrongAugment,
    add_gaussian_noise,
    gaussian_blur,
    jitter_hsv,
    make_augment,
    random_scale,
    scale_exposure,
    scale_saturation,
    shift_hue,
)


def _image(seed=0, shape=(24, 32, 3)):
    return np.random.default_rng(seed).random(shape, dtype=np.float32)


def _hsv_reference(image):
    """colorsys (independent of OpenCV): H in degrees, S, V in [0, 1]."""
    flat = image.reshape(-1, 3).astype(np.float64)
    hsv = np.array([colorsys.rgb_to_hsv(*p) for p in flat])
    hsv[:, 0] *= 360.0
    return hsv.reshape(image.shape)


def _hue_distance(a, b):
    d = np.abs(a - b) % 360.0
    return np.minimum(d, 360.0 - d)


class TestJitterHsv:
    def test_hue_shift_changes_hue_not_value_or_saturation(self):
        img = _image()
        out = shift_hue(img, 40.0)
        ref_in, ref_out = _hsv_reference(img), _hsv_reference(out)
        np.testing.assert_allclose(ref_out[..., 2], ref_in[..., 2], atol=1e-5)
        np.testing.assert_allclose(ref_out[..., 1], ref_in[..., 1], atol=1e-4)
        chromatic = ref_in[..., 1] > 0.05
        d = _hue_distance(ref_out[..., 0], (ref_in[..., 0] + 40.0) % 360.0)
        assert d[chromatic].max() < 0.05

    def test_hue_shift_full_turn_is_identity(self):
        img = _image(1)
        np.testing.assert_allclose(shift_hue(img, 360.0), img, atol=1e-5)

    def test_saturation_scales_saturation_only(self):
        img = _image(2)
        out = scale_saturation(img, 0.5)
        ref_in, ref_out = _hsv_reference(img), _hsv_reference(out)
        np.testing.assert_allclose(ref_out[..., 1], 0.5 * ref_in[..., 1], atol=1e-5)
        np.testing.assert_allclose(ref_out[..., 2], ref_in[..., 2], atol=1e-5)

    def test_zero_saturation_gives_grey(self):
        out = scale_saturation(_image(3), 0.0)
        np.testing.assert_allclose(out[..., 0], out[..., 1], atol=1e-6)
        np.testing.assert_allclose(out[..., 1], out[..., 2], atol=1e-6)

    def test_exposure_scales_value_with_clipping(self):
        img = _image(4)
        out = scale_exposure(img, 1.5)
        ref_in, ref_out = _hsv_reference(img), _hsv_reference(out)
        np.testing.assert_allclose(ref_out[..., 2], np.minimum(1.5 * ref_in[..., 2], 1.0), atol=1e-5)
        darker = scale_exposure(img, 0.5)
        np.testing.assert_allclose(darker, 0.5 * img, atol=1e-5)  # V scaling at constant H, S is RGB scaling

    def test_identity(self):
        img = _image(5)
        np.testing.assert_allclose(jitter_hsv(img), img, atol=1e-6)

    def test_does_not_modify_input(self):
        img = _image(6)
        before = img.copy()
        jitter_hsv(img, 10.0, 1.2, 0.8)
        np.testing.assert_array_equal(img, before)

    def test_empty_image(self):
        out = jitter_hsv(np.zeros((0, 5, 3), np.float32), 10.0, 1.2, 1.2)
        assert out.shape == (0, 5, 3)

    @pytest.mark.parametrize(
        "image, exc, match",
        [
            (np.zeros((4, 4, 3), np.float64), TypeError, "image: expected dtype float32"),
            (np.zeros((4, 4), np.float32), ValueError, r"image: expected shape \(H, W, 3\)"),
            ([[0.0]], TypeError, "image: expected a numpy array"),
        ],
    )
    def test_bad_image(self, image, exc, match):
        with pytest.raises(exc, match=match):
            jitter_hsv(image, 1.0)

    def test_bad_factors(self):
        with pytest.raises(ValueError, match="saturation, exposure"):
            jitter_hsv(_image(), saturation=-1.0)
        with pytest.raises(ValueError, match="hue_deg"):
            jitter_hsv(_image(), hue_deg=float("nan"))


class TestNoise:
    def test_std_matches(self):
        img = np.full((200, 200, 3), 0.5, np.float32)
        out = add_gaussian_noise(img, 0.02, np.random.default_rng(0))
        diff = (out - img).astype(np.float64)
        assert abs(diff.std() - 0.02) < 0.0005
        assert abs(diff.mean()) < 0.0005

    def test_seeded(self):
        img = _image(7)
        a = add_gaussian_noise(img, 0.05, np.random.default_rng(3))
        b = add_gaussian_noise(img, 0.05, np.random.default_rng(3))
        np.testing.assert_array_equal(a, b)

    def test_clipped_and_zero_std(self):
        img = _image(8)
        out = add_gaussian_noise(img, 0.5, np.random.default_rng(0))
        assert out.min() >= 0.0 and out.max() <= 1.0
        np.testing.assert_array_equal(add_gaussian_noise(img, 0.0, np.random.default_rng(0)), img)

    def test_bad_std(self):
        with pytest.raises(ValueError, match="std: expected a finite value >= 0"):
            add_gaussian_noise(_image(), -0.1, np.random.default_rng(0))


class TestBlur:
    def test_matches_separable_reference(self):
        img = _image(9, (20, 20, 3))
        sigma = 1.0
        out = gaussian_blur(img, sigma)
        r = int(np.ceil(3 * sigma))
        x = np.arange(-r, r + 1)
        g = np.exp(-(x**2) / (2 * sigma**2))
        g /= g.sum()
        pad = np.pad(img.astype(np.float64), ((r, r), (r, r), (0, 0)), mode="reflect")
        rows = sum(g[i] * pad[i : i + 20] for i in range(2 * r + 1))
        ref = sum(g[i] * rows[:, i : i + 20] for i in range(2 * r + 1))
        np.testing.assert_allclose(out, ref, atol=1e-5)

    def test_preserves_mean_of_constant(self):
        img = np.full((10, 10, 3), 0.3, np.float32)
        np.testing.assert_allclose(gaussian_blur(img, 2.0), img, atol=1e-6)

    def test_bad_sigma(self):
        with pytest.raises(ValueError, match="sigma"):
            gaussian_blur(_image(), -1.0)


class TestRandomScale:
    def test_range_and_both_sides(self):
        rng = np.random.default_rng(0)
        s = np.array([random_scale(rng, 1.5) for _ in range(2000)])
        assert s.min() >= 1 / 1.5 - 1e-12 and s.max() <= 1.5 + 1e-12
        assert 0.4 < (s > 1).mean() < 0.6

    def test_bad_limit(self):
        with pytest.raises(ValueError, match="limit"):
            random_scale(np.random.default_rng(0), 0.5)


class TestAugment:
    def test_seeded_and_in_range(self):
        aug = Augment()
        img = _image(10)
        a = aug(img, np.random.default_rng(5))
        b = aug(img, np.random.default_rng(5))
        np.testing.assert_array_equal(a, b)
        assert a.dtype == np.float32 and a.shape == img.shape
        assert a.min() >= 0.0 and a.max() <= 1.0
        assert not np.array_equal(a, aug(img, np.random.default_rng(6)))

    def test_hue_range_respected(self):
        aug = Augment(hue=0.05, saturation=1.0, exposure=1.0, noise_prob=0.0, blur_prob=0.0)
        img = np.zeros((1, 1, 3), np.float32)
        img[0, 0] = (1.0, 0.0, 0.0)  # hue 0
        hues = []
        for seed in range(200):
            out = aug(img, np.random.default_rng(seed))
            hues.append(_hsv_reference(out)[0, 0, 0])
        d = _hue_distance(np.array(hues), 0.0)
        assert d.max() <= 18.0 + 0.01
        assert d.max() > 12.0

    def test_disabled_is_identity(self):
        aug = Augment(hue=0.0, saturation=1.0, exposure=1.0, noise_prob=0.0, blur_prob=0.0)
        img = _image(11)
        np.testing.assert_allclose(aug(img, np.random.default_rng(0)), img, atol=1e-6)

    def test_exposure_range_respected(self):
        aug = Augment(hue=0.0, saturation=1.0, exposure=2.0, noise_prob=0.0, blur_prob=0.0)
        img = np.full((1, 1, 3), 0.25, np.float32)
        vals = np.array([aug(img, np.random.default_rng(s))[0, 0, 0] for s in range(200)])
        assert vals.min() >= 0.125 - 1e-6 and vals.max() <= 0.5 + 1e-6
        assert vals.min() < 0.15 and vals.max() > 0.45

    @pytest.mark.parametrize(
        "kwargs, match",
        [
            ({"hue": 0.7}, "hue: expected 0 <= hue <= 0.5"),
            ({"saturation": 0.5}, "saturation: expected a finite factor >= 1"),
            ({"noise_prob": 2.0}, "noise_prob: expected a probability"),
            ({"noise_std": (0.1, 0.0)}, "noise_std: expected"),
            ({"blur_sigma": (-1.0, 1.0)}, "blur_sigma: expected"),
        ],
    )
    def test_bad_config(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            Augment(**kwargs)

    def test_bad_rng(self):
        with pytest.raises(TypeError, match="rng: expected a numpy.random.Generator"):
            Augment()(_image(), 0)


class TestStrongAugment:
    def test_same_seed_same_image_other_seed_other_image(self):
        img = _image(shape=(64, 64, 3))
        aug = StrongAugment()
        outs = [aug(img, np.random.default_rng(s)) for s in range(12)]
        again = [aug(img, np.random.default_rng(s)) for s in range(12)]
        for a, b in zip(outs, again):
            np.testing.assert_array_equal(a, b)
        changed = [not np.array_equal(o, img) for o in outs]
        assert 6 <= sum(changed) < 12  # prob 0.8: most seeds augment, some leave the image as it is

    def test_output_is_a_new_float32_image_in_range(self):
        img = _image(shape=(40, 56, 3))
        before = img.copy()
        for s in range(20):
            out = StrongAugment()(img, np.random.default_rng(s))
            assert out.dtype == np.float32 and out.shape == img.shape and out.flags.c_contiguous
            assert out.min() >= 0.0 and out.max() <= 1.0
            assert out is not img
        np.testing.assert_array_equal(img, before)

    def test_prob_zero_is_identity_and_one_always_augments(self):
        img = _image(shape=(32, 32, 3))
        for s in range(10):
            np.testing.assert_array_equal(StrongAugment(prob=0.0)(img, np.random.default_rng(s)), img)
        assert all(not np.array_equal(StrongAugment(prob=1.0)(img, np.random.default_rng(s)), img) for s in range(10))

    def test_point_operations_against_their_formulas(self):
        img = _image(shape=(8, 8, 3))
        grey = img @ np.array([0.299, 0.587, 0.114], np.float32)
        r = np.random.default_rng(3)
        f = np.random.default_rng(3).uniform(0.3, 2.0)
        np.testing.assert_allclose(_POINT_OPS["brightness"](img, r), img * f, rtol=1e-6)
        a = np.random.default_rng(4).uniform(0.0, 3.0)
        np.testing.assert_allclose(
            _POINT_OPS["colour"](img, np.random.default_rng(4)),
            grey[..., None] + a * (img - grey[..., None]),
            rtol=1e-5,
            atol=1e-6,
        )
        c = np.random.default_rng(5).uniform(0.5, 2.2)
        mean = img.reshape(-1, 3).mean(0)
        np.testing.assert_allclose(
            _POINT_OPS["linear_contrast"](img, np.random.default_rng(5)), mean + c * (img - mean), rtol=1e-5, atol=1e-6
        )
        flip = np.random.default_rng(6).random(3) < 0.2
        np.testing.assert_allclose(
            _POINT_OPS["invert"](img, np.random.default_rng(6)), np.where(flip, 1 - img, img), atol=1e-7
        )

    def test_empty_image(self):
        out = StrongAugment(prob=1.0)(np.zeros((0, 0, 3), np.float32), np.random.default_rng(0))
        assert out.shape == (0, 0, 3)

    def test_bad_input(self):
        with pytest.raises(ValueError, match="prob: expected a probability in \\[0, 1\\], got 1.5"):
            StrongAugment(prob=1.5)
        with pytest.raises(TypeError, match="image: expected dtype float32"):
            StrongAugment()(np.zeros((4, 4, 3), np.uint8), np.random.default_rng(0))
        with pytest.raises(TypeError, match="rng: expected a numpy.random.Generator"):
            StrongAugment()(_image(), 0)


def test_make_augment_recipes():
    assert AUGMENT_RECIPES == ("basic", "strong")
    assert isinstance(make_augment("basic"), Augment)
    assert isinstance(make_augment("strong"), StrongAugment)
    with pytest.raises(ValueError, match="augment_recipe: expected one of basic, strong, got 'x'"):
        make_augment("x")

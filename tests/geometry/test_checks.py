import pytest
import torch

from objmap.geometry import ShapeError, check_intrinsics, check_shape, check_transform


class TestCheckShape:
    def test_binds_names(self):
        assert check_shape(torch.zeros(2, 5, 3), ["B", "N", "3"]) == {"B": 2, "N": 5}

    def test_wildcard(self):
        assert check_shape(torch.zeros(2, 7, 4, 4), ["*", "4", "4"]) == {}
        assert check_shape(torch.zeros(4, 4), ["*", "4", "4"]) == {}

    @pytest.mark.parametrize(
        "shape, spec",
        [((2, 5, 2), ["B", "N", "3"]), ((5, 3), ["B", "N", "3"]), ((3, 4), ["N", "N"]), ((3,), ["*", "4", "4"])],
    )
    def test_mismatch_names_argument(self, shape, spec):
        with pytest.raises(ShapeError, match=r"points: expected shape .* got"):
            check_shape(torch.zeros(shape), spec, "points")

    def test_not_a_tensor(self):
        with pytest.raises(ShapeError, match="points: expected a torch.Tensor"):
            check_shape([1, 2, 3], ["3"], "points")


class TestCheckTransform:
    def test_accepts_rigid(self):
        check_transform(torch.eye(4), "pose")

    def test_rejects_bad_last_row(self):
        T = torch.eye(4)
        T[3, 0] = 1
        with pytest.raises(ValueError, match="pose: expected a homogeneous"):
            check_transform(T, "pose")

    def test_rejects_nan(self):
        T = torch.eye(4)
        T[0, 3] = float("nan")
        with pytest.raises(ValueError, match="pose: expected finite"):
            check_transform(T, "pose")

    def test_rejects_3x3(self):
        with pytest.raises(ShapeError, match="pose"):
            check_transform(torch.eye(3), "pose")


class TestCheckIntrinsics:
    def test_rejects_non_3x3(self):
        with pytest.raises(ShapeError, match="K"):
            check_intrinsics(torch.eye(4))

    def test_rejects_zero_focal(self):
        with pytest.raises(ValueError, match="K: expected positive focal"):
            check_intrinsics(torch.zeros(3, 3))

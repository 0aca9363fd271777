"""The phantom test (movers.py): obstacle vectors on what the people detector saw move, nearer
than their column's floor contact allows, are no obstacles; everything else stays one."""
from __future__ import annotations

import numpy as np

from robotapp.perception.moving import MovingResult
from robotapp.perception.movers import phantom_movers

W, H, SCALE = 160, 120, 0.5          # the detector's work image: half of a 320 x 240 frame


def result(mask_box=(40, 10, 60, 40), contact_row=45, near_m=10.0, fits=True) -> MovingResult:
    """A person crossing far ahead: moving pixels in mask_box (x0, y0, x1, y1 work px), their
    feet at contact_row in every column, so nothing above that row is nearer than near_m."""
    mask = np.zeros((H, W), bool)
    x0, y0, x1, y1 = mask_box
    mask[y0:y1, x0:x1] = True
    return MovingResult(mask=mask, blobs=[], tracks=[], scale=SCALE,
                        contact_row=np.full(W, contact_row, np.int16) if fits else None,
                        near_rho=np.full(W, 1 / near_m, np.float32) if fits else None)


def veto(res, pts, depth_m, dilate_px=2, ratio=2.0):
    pts = np.asarray(pts, float)
    return phantom_movers(res, pts[:, 0], pts[:, 1], np.asarray(depth_m, float), dilate_px, ratio)


def test_a_vector_on_a_mover_read_far_nearer_than_its_contact_is_a_phantom():
    # full-resolution pixels: (100, 40) is work (50, 20), inside the mover
    assert veto(result(), [(100, 40)], [0.4]).tolist() == [True]


def test_what_the_view_allows_stays_an_obstacle():
    res = result()
    out = veto(res, [(100, 40),       # on the mover, at 6 m: the bound (10 m / 2 = 5 m) allows it
                     (200, 40),       # a static pixel (work x 100): not the detector's mover
                     (100, 96),       # on the mover's columns but below the contact (work row 48)
                     (100, 40)],      # flow depth unknown
               [6.0, 0.4, 0.4, np.nan])
    assert out.tolist() == [False, False, False, False]


def test_the_mask_grows_by_dilate_px_to_cover_an_outline_and_a_frame_of_motion():
    # work x 61 and 62 are 2 and 3 px right of the mover's last column (59)
    res = result()
    assert veto(res, [(122, 40), (124, 40)], [0.4, 0.4]).tolist() == [True, False]
    assert veto(res, [(122, 40)], [0.4], dilate_px=0).tolist() == [False]


def test_no_contact_in_the_column_no_bound_no_phantom():
    assert veto(result(contact_row=-1), [(100, 40)], [0.4]).tolist() == [False]


def test_a_run_whose_scene_did_not_fit_the_egomotion_vetoes_nothing():
    assert not veto(result(fits=False), [(100, 40)], [0.4]).any()
    assert not phantom_movers(None, np.array([100.0]), np.array([40.0]), np.array([0.4]), 2, 2.0).any()


def test_the_ratio_sets_how_much_nearer_than_the_bound():
    res = result(near_m=1.0)
    assert veto(res, [(100, 40), (100, 40)], [0.45, 0.55]).tolist() == [True, False]
    assert veto(res, [(100, 40)], [0.45], ratio=3.0).tolist() == [False]

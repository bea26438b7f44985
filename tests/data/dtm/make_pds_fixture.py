"""Writes mars_dtm_crop.IMG: the HiRISE crop mars_dtm.npy as a PDS3 image with an attached
label in HiRISE DTM style (PC_REAL float32, MISSING_CONSTANT 16#FF7FFFFB#, MAP_SCALE), the
first 3 columns and one post set to the missing constant, to test the PDS3 path of
gnc-meta dtm import. Run from this folder: python make_pds_fixture.py"""

import numpy as np

RECORD_BYTES = 280  # one image line: 70 samples x 4 bytes
z = np.load("mars_dtm.npy").astype("<f4")  # (120, 70), elevations [m], 1.01 m posts
missing = np.array([0xFF7FFFFB], np.uint32).view("<f4")[0]
z[:, :3] = missing
z[60, 40] = missing
lines, samples = z.shape


def label(label_records: int) -> str:
    return f"""PDS_VERSION_ID = PDS3
RECORD_TYPE = FIXED_LENGTH
RECORD_BYTES = {RECORD_BYTES}
FILE_RECORDS = {label_records + lines}
LABEL_RECORDS = {label_records}
^IMAGE = {label_records + 1}
PRODUCT_ID = "GNC_META_TEST_CROP_OF_DTEEC_010228_1490_016320_1490_A01"
OBJECT = IMAGE
  LINES = {lines}
  LINE_SAMPLES = {samples}
  SAMPLE_TYPE = PC_REAL
  SAMPLE_BITS = 32
  UNIT = METER
  MISSING_CONSTANT = 16#FF7FFFFB#
  VALID_MINIMUM = -8000.0
END_OBJECT = IMAGE
OBJECT = IMAGE_MAP_PROJECTION
  MAP_PROJECTION_TYPE = EQUIRECTANGULAR
  MAP_SCALE = 1.01 <METERS/PIXEL>
END_OBJECT = IMAGE_MAP_PROJECTION
END
"""


records = 1
while len(label(records).encode()) > records * RECORD_BYTES:
    records += 1
text = label(records).encode().ljust(records * RECORD_BYTES, b" ")
with open("mars_dtm_crop.IMG", "wb") as f:
    f.write(text + z.tobytes())

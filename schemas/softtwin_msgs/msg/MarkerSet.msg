# Set of N 2D or 3D markers. units "mm": frame header.frame_id (robot base);
# units "px": image pixels (x right, y down, origin top-left). header.stamp: acquisition time.
std_msgs/Header header
uint8 DIMS_2D=2
uint8 DIMS_3D=3
string source               # "ffnn", "truth", "footage", ...
string units                # "mm" or "px"
uint8 dims                  # 2 or 3
uint32[] ids                # N marker ids
float64[] positions         # N*dims, row-major (x0, y0[, z0], x1, ...)
float32[] confidence        # empty or N values in [0, 1]

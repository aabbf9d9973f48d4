# Counters and timings of one pipeline stage, published about once a second.
# Counts are cumulative since the stage started; rates and percentiles cover the last window_s.
# Times in us, rates in Hz. header.stamp: wall-clock time at the end of the window.
std_msgs/Header header
string stage                # "ffnn", "shape", "skin", "recorder", ...
string robot                # robot id
float64 window_s            # length of the window the rates and percentiles cover
uint64 in_count             # messages received
uint64 out_count            # messages published
uint64 dropped_count        # messages dropped (queue full, too late, ...)
uint64 decode_error_count   # payloads that failed to decode
uint64 step_error_count     # step() calls that raised
float64 rate_in_hz
float64 rate_out_hz
float64 step_time_p50_us
float64 step_time_p99_us
float64 latency_p50_us      # header stamp (acquisition) to publish
float64 latency_p99_us

# Test type: a message made only of scalars, with a default value.
float64 x 0.5
float64 y
int8 z

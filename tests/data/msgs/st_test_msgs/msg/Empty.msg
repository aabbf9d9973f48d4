# Test type: no fields at all (only a constant).
int32 ANSWER=42

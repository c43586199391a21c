#version 330 core
// Transform feedback check: doubles its input plus the SHIFT define.
in float in_value;
out float out_value;

void main() {
    out_value = 2.0 * in_value + SHIFT;
}

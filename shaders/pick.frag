#version 330 core
// Writes the item's id into an R32F target: objects i + 1, lights -(j + 1), 0 = nothing
// (integers up to 2^24 are exact in float32).

uniform float u_id;

out float f_id;

void main() {
    f_id = u_id;
}

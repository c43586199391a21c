#version 330 core
// Depth-only shadow pass: nothing to write but the depth the rasteriser computes.

void main() {
}

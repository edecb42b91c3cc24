#version 330 core
// Depth-only pass of the key light's shadow map: the head in the light's orthographic view.
uniform mat4 u_light_mvp;
in vec3 in_position;
void main() { gl_Position = u_light_mvp * vec4(in_position, 1.0); }

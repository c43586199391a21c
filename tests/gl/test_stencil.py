"""gl/stencil.py: moderngl's depth texture with stencil storage, and the stencil test."""

from __future__ import annotations

import numpy as np

from lightslab.gl.context import bind_default_framebuffer
from lightslab.gl.stencil import stencil_gl

W, H = 64, 48

_VS = """#version 330 core
uniform float u_z;
uniform float u_scale;
void main() {
    vec2 p = vec2(float((gl_VertexID & 1) * 4 - 1), float((gl_VertexID & 2) * 2 - 1));
    gl_Position = vec4(p * u_scale, u_z, 1.0);
}
"""
_FS = """#version 330 core
uniform vec4 u_color;
out vec4 color;
void main() { color = u_color; }
"""


def test_stencil_marks_and_culls(gl_clean):
    ctx = gl_clean
    st = stencil_gl(ctx)
    depth = ctx.depth_texture((W, H))
    st.make_depth_stencil(depth)
    color = ctx.texture((W, H), 4, dtype="f4")
    fbo = ctx.framebuffer([color], depth)
    st.attach(fbo, depth)
    prog = ctx.program(vertex_shader=_VS, fragment_shader=_FS)
    vao = ctx.vertex_array(prog, [])
    try:
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        st.clear(0)
        # a small triangle in front (depth 0.25 in window space) writes 1 where it passes the depth test
        ctx.enable(ctx.DEPTH_TEST)
        st.write(1)
        prog["u_z"], prog["u_scale"], prog["u_color"] = -0.5, 0.25, (0.0, 0.0, 0.0, 0.0)
        vao.render(vertices=3)
        # a full-screen draw behind it (depth 0.75) writes 2 only where its depth test passes: not
        # under the small triangle (stencil stays 1 there)
        st.write(2)
        prog["u_z"], prog["u_scale"] = 0.5, 1.0
        vao.render(vertices=3)
        ctx.disable(ctx.DEPTH_TEST)
        # the depth is moderngl's to read, as before
        d = np.frombuffer(depth.read(), dtype=np.float32).reshape(H, W)
        small = np.isclose(d, 0.25, atol=1e-4)
        # the small triangle's pixels: centres inside (24, 18), (56, 18), (24, 42) in window
        # coordinates (rows from the bottom, as GL reads); none lies on an edge
        y, x = np.mgrid[0:H, 0:W] + 0.5
        inside = (x > 24) & (y > 18) & (3 * (x - 24) + 4 * (y - 18) < 96)
        assert np.array_equal(small, inside) and np.isclose(d[~small], 0.75, atol=1e-4).all()
        for func, ref, expect in (("==", 1, small), ("==", 2, ~small), ("!=", 0, np.ones_like(small))):
            fbo.clear(0.0, 0.0, 0.0, 0.0)  # (moderngl clears colour and depth, never the stencil)
            st.test(func, ref)
            prog["u_color"] = (1.0, 1.0, 1.0, 1.0)
            vao.render(vertices=3)
            drawn = np.frombuffer(color.read(), dtype=np.float32).reshape(H, W, 4)[..., 0] > 0.5
            assert (drawn == expect).all(), (func, ref)
        st.off()
        fbo.clear(0.0, 0.0, 0.0, 0.0)
        vao.render(vertices=3)  # the test is off again: every pixel
        assert (np.frombuffer(color.read(), dtype=np.float32).reshape(H, W, 4)[..., 0] > 0.5).all()
    finally:
        st.off()
        bind_default_framebuffer(ctx)  # (never release the bound framebuffer: see gl/context.py)
        vao.release()
        prog.release()
        fbo.release()
        color.release()
        depth.release()

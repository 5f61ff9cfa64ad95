// One pass writes metric depth (camera-frame z, metres) and the part id of every pixel.
// Vertices are world-space triangle soup; each vertex carries its triangle's part id.

struct View {
    clip_from_world: mat4x4<f32>,
    camera_from_world: mat4x4<f32>,
};

@group(0) @binding(0) var<uniform> view: View;

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    // Camera z is affine in world coordinates, so perspective-correct interpolation is exact.
    @location(0) depth_m: f32,
    @location(1) @interpolate(flat) part: u32,
};

@vertex
fn vs_main(@location(0) position: vec3<f32>, @location(1) part: u32) -> VertexOut {
    let world = vec4<f32>(position, 1.0);
    var out: VertexOut;
    out.clip = view.clip_from_world * world;
    out.depth_m = (view.camera_from_world * world).z;
    out.part = part;
    return out;
}

struct FragmentOut {
    @location(0) depth_m: f32,
    @location(1) part: u32,
};

@fragment
fn fs_main(in: VertexOut) -> FragmentOut {
    var out: FragmentOut;
    out.depth_m = in.depth_m;
    out.part = in.part;
    return out;
}

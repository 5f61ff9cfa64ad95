//! The wgpu depth renderer: headless, Vulkan only (lavapipe on CPU-only machines; without a
//! Vulkan driver wgpu would silently pick GL, which cannot copy depth). One render pass per
//! view writes camera-z depth (R32Float) and part id (R32Uint) with a Depth32Float z-test; all
//! views of a call go in one submission; rows are padded to 256 bytes for readback. The device,
//! pipeline and per-size targets are created once per renderer and reused across frames.

use parry3d::na::Matrix4;
use wgpu::util::DeviceExt;

use super::{Camera, Frame, PosedScene, RenderError, NO_PART};

const NEAR_M: f64 = 0.05;
const FAR_M: f64 = 100.0;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Vertex {
    position: [f32; 3],
    part: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ViewUniform {
    clip_from_world: [f32; 16],
    camera_from_world: [f32; 16],
}

/// Render targets and readback buffers for one view slot of a given size.
struct Slot {
    width: u32,
    height: u32,
    depth_target: wgpu::Texture,
    part_target: wgpu::Texture,
    z_buffer: wgpu::Texture,
    depth_readback: wgpu::Buffer,
    part_readback: wgpu::Buffer,
}

pub struct GpuRenderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::RenderPipeline,
    bind_layout: wgpu::BindGroupLayout,
    slots: Vec<Slot>,
    adapter_name: String,
}

fn padded_row_bytes(width: u32) -> u32 {
    let unpadded = width * 4;
    unpadded.div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT
}

impl GpuRenderer {
    /// Opens the best Vulkan adapter (discrete, integrated, virtual, then CPU).
    pub fn new() -> Result<Self, RenderError> {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = wgpu::Backends::VULKAN;
        let instance = wgpu::Instance::new(desc);
        let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::VULKAN));
        let rank = |t: wgpu::DeviceType| match t {
            wgpu::DeviceType::DiscreteGpu => 0,
            wgpu::DeviceType::IntegratedGpu => 1,
            wgpu::DeviceType::VirtualGpu => 2,
            wgpu::DeviceType::Cpu => 3,
            wgpu::DeviceType::Other => 4,
        };
        let adapter = adapters
            .into_iter()
            .min_by_key(|a| rank(a.get_info().device_type))
            .ok_or_else(|| {
                RenderError::NoAdapter(
                    "no Vulkan adapter (install a Vulkan driver, e.g. Debian's mesa-vulkan-drivers for lavapipe)"
                        .into(),
                )
            })?;
        let info = adapter.get_info();
        let adapter_name = format!("{} ({:?}, {})", info.name, info.device_type, info.driver_info);
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("khfarm depth"),
            required_limits: wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits()),
            ..Default::default()
        }))
        .map_err(|e| RenderError::Device(e.to_string()))?;
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("depth.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("../../shaders/depth.wgsl").into()),
        });
        let bind_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("view"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("depth"),
            bind_group_layouts: &[Some(&bind_layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("depth"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: std::mem::size_of::<Vertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Uint32],
                })],
            },
            primitive: wgpu::PrimitiveState {
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: wgpu::TextureFormat::Depth32Float,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[
                    Some(wgpu::TextureFormat::R32Float.into()),
                    Some(wgpu::TextureFormat::R32Uint.into()),
                ],
            }),
            multiview_mask: None,
            cache: None,
        });
        Ok(Self {
            device,
            queue,
            pipeline,
            bind_layout,
            slots: Vec::new(),
            adapter_name,
        })
    }

    pub fn adapter_name(&self) -> &str {
        &self.adapter_name
    }

    fn slot(device: &wgpu::Device, width: u32, height: u32) -> Slot {
        let target = |format, usage, label| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: wgpu::Extent3d {
                    width,
                    height,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let color = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC;
        let bytes = (padded_row_bytes(width) * height) as u64;
        let readback = |label| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: bytes,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        };
        Slot {
            width,
            height,
            depth_target: target(wgpu::TextureFormat::R32Float, color, "depth_m"),
            part_target: target(wgpu::TextureFormat::R32Uint, color, "part"),
            z_buffer: target(
                wgpu::TextureFormat::Depth32Float,
                wgpu::TextureUsages::RENDER_ATTACHMENT,
                "z",
            ),
            depth_readback: readback("depth readback"),
            part_readback: readback("part readback"),
        }
    }

    pub fn render(&mut self, scene: &PosedScene, cameras: &[Camera]) -> Result<Vec<Frame>, RenderError> {
        // Slots are kept per position and reused while the size matches.
        for (n, cam) in cameras.iter().enumerate() {
            let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
            if n >= self.slots.len() {
                self.slots.push(Self::slot(&self.device, w, h));
            } else if self.slots[n].width != w || self.slots[n].height != h {
                self.slots[n] = Self::slot(&self.device, w, h);
            }
        }
        let vertices: Vec<Vertex> = scene
            .triangles
            .iter()
            .zip(&scene.part)
            .flat_map(|(t, &p)| {
                t.map(|position| Vertex {
                    position,
                    part: p as u32,
                })
            })
            .collect();
        let vertex_buffer = self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("scene"),
            contents: bytemuck::cast_slice(&vertices),
            usage: wgpu::BufferUsages::VERTEX,
        });
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("views") });
        let mut bind_groups = Vec::with_capacity(cameras.len());
        for cam in cameras {
            let uniform = view_uniform(cam);
            let buffer = self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("view"),
                contents: bytemuck::bytes_of(&uniform),
                usage: wgpu::BufferUsages::UNIFORM,
            });
            bind_groups.push(self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("view"),
                layout: &self.bind_layout,
                entries: &[wgpu::BindGroupEntry {
                    binding: 0,
                    resource: buffer.as_entire_binding(),
                }],
            }));
        }
        for (n, _) in cameras.iter().enumerate() {
            let slot = &self.slots[n];
            let depth_view = slot.depth_target.create_view(&Default::default());
            let part_view = slot.part_target.create_view(&Default::default());
            let z_view = slot.z_buffer.create_view(&Default::default());
            {
                let attachment = |view, clear: f64| {
                    Some(wgpu::RenderPassColorAttachment {
                        view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color {
                                r: clear,
                                g: 0.0,
                                b: 0.0,
                                a: 0.0,
                            }),
                            store: wgpu::StoreOp::Store,
                        },
                    })
                };
                let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("view"),
                    color_attachments: &[attachment(&depth_view, 0.0), attachment(&part_view, NO_PART as f64)],
                    depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                        view: &z_view,
                        depth_ops: Some(wgpu::Operations {
                            load: wgpu::LoadOp::Clear(1.0),
                            store: wgpu::StoreOp::Discard,
                        }),
                        stencil_ops: None,
                    }),
                    timestamp_writes: None,
                    occlusion_query_set: None,
                    multiview_mask: None,
                });
                pass.set_pipeline(&self.pipeline);
                pass.set_bind_group(0, &bind_groups[n], &[]);
                pass.set_vertex_buffer(0, vertex_buffer.slice(..));
                pass.draw(0..vertices.len() as u32, 0..1);
            }
            let copy = |texture: &wgpu::Texture, buffer: &wgpu::Buffer, encoder: &mut wgpu::CommandEncoder| {
                encoder.copy_texture_to_buffer(
                    wgpu::TexelCopyTextureInfo {
                        texture,
                        mip_level: 0,
                        origin: wgpu::Origin3d::ZERO,
                        aspect: wgpu::TextureAspect::All,
                    },
                    wgpu::TexelCopyBufferInfo {
                        buffer,
                        layout: wgpu::TexelCopyBufferLayout {
                            offset: 0,
                            bytes_per_row: Some(padded_row_bytes(slot.width)),
                            rows_per_image: Some(slot.height),
                        },
                    },
                    wgpu::Extent3d {
                        width: slot.width,
                        height: slot.height,
                        depth_or_array_layers: 1,
                    },
                );
            };
            copy(&slot.depth_target, &slot.depth_readback, &mut encoder);
            copy(&slot.part_target, &slot.part_readback, &mut encoder);
        }
        self.queue.submit([encoder.finish()]);
        for slot in &self.slots[..cameras.len()] {
            for buffer in [&slot.depth_readback, &slot.part_readback] {
                buffer.slice(..).map_async(wgpu::MapMode::Read, |_| {});
            }
        }
        // Bounded, so that a lost or stuck device becomes a reported error, never a hang.
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: None,
                timeout: Some(std::time::Duration::from_secs(120)),
            })
            .map_err(|e| RenderError::Device(e.to_string()))?;
        let mut frames = Vec::with_capacity(cameras.len());
        for slot in &self.slots[..cameras.len()] {
            let mut frame = Frame::empty(slot.width, slot.height);
            let row = padded_row_bytes(slot.width) as usize;
            let w = slot.width as usize;
            {
                let mapped = |b: &wgpu::Buffer| {
                    b.slice(..)
                        .get_mapped_range()
                        .map_err(|e| RenderError::Device(format!("readback failed: {e}")))
                };
                let depth = mapped(&slot.depth_readback)?;
                let part = mapped(&slot.part_readback)?;
                for j in 0..slot.height as usize {
                    let d: &[f32] = bytemuck::cast_slice(&depth[j * row..j * row + 4 * w]);
                    let p: &[u32] = bytemuck::cast_slice(&part[j * row..j * row + 4 * w]);
                    frame.depth_m[j * w..(j + 1) * w].copy_from_slice(d);
                    for (dst, &src) in frame.part[j * w..(j + 1) * w].iter_mut().zip(p) {
                        *dst = src.min(NO_PART as u32) as u16;
                    }
                }
            }
            slot.depth_readback.unmap();
            slot.part_readback.unmap();
            frames.push(frame);
        }
        Ok(frames)
    }
}

/// clip_from_world and camera_from_world, column-major, for an OpenCV pinhole camera sampled at
/// pixel centres (see the module docs of `render`).
fn view_uniform(cam: &Camera) -> ViewUniform {
    let k = cam.intrinsics;
    let (w, h) = (k.width as f64, k.height as f64);
    let a = FAR_M / (FAR_M - NEAR_M);
    let b = -NEAR_M * FAR_M / (FAR_M - NEAR_M);
    #[rustfmt::skip]
    let clip_from_camera = Matrix4::new(
        2.0 * k.fx / w, 0.0, 2.0 * k.cx / w - 1.0, 0.0,
        0.0, -2.0 * k.fy / h, 1.0 - 2.0 * k.cy / h, 0.0,
        0.0, 0.0, a, b,
        0.0, 0.0, 1.0, 0.0,
    );
    let camera_from_world = cam.world_from_camera.inverse().to_homogeneous();
    let clip_from_world = clip_from_camera * camera_from_world;
    let to_f32 = |m: Matrix4<f64>| {
        let mut out = [0f32; 16];
        for (o, v) in out.iter_mut().zip(m.as_slice()) {
            *o = *v as f32;
        }
        out
    };
    ViewUniform {
        clip_from_world: to_f32(clip_from_world),
        camera_from_world: to_f32(camera_from_world),
    }
}

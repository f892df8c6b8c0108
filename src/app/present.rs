//! The present path: pixels' texture → `shaders/present.wgsl` → surface, then egui on top.
//!
//! pixels owns the device, the surface and the backing texture; its
//! `render_with` uploads the pixel buffer and hands us the encoder and the
//! surface view. We do not use pixels' `ScalingRenderer`: it samples an
//! 8-bit sRGB buffer and scales by integer steps with borders, while the
//! viewer needs a linear HDR buffer (Rgba16Float) stretched by an arbitrary
//! resolution scale, with exposure and tonemapping on the GPU. So our own
//! pipeline reads pixels' texture directly, and egui-wgpu draws in a second
//! pass that loads the result.

use pixels::wgpu;

use raypack::config::Upscale;

/// The pixel format of the traced frame in pixels' buffer.
pub const FRAME_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba16Float;

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    exposure: f32,
    flags: u32,
    _pad: [f32; 2],
}

const FLAG_TONEMAP: u32 = 1;
const FLAG_ENCODE_SRGB: u32 = 2;

/// What the present pass needs besides the frame itself.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PresentParams {
    pub exposure: f32,
    pub tonemap: bool,
    pub upscale: Upscale,
}

/// egui's output for one UI pass, ready to draw.
pub struct EguiFrame {
    pub primitives: Vec<egui::ClippedPrimitive>,
    pub screen: egui_wgpu::ScreenDescriptor,
}

pub struct Presenter {
    pipeline: wgpu::RenderPipeline,
    layout: wgpu::BindGroupLayout,
    nearest: wgpu::Sampler,
    linear: wgpu::Sampler,
    uniform: wgpu::Buffer,
    /// For pixels' current texture: [nearest, linear].
    bind_groups: [wgpu::BindGroup; 2],
    params: Params,
    target_format: wgpu::TextureFormat,
    pub egui: egui_wgpu::Renderer,
}

impl Presenter {
    pub fn new(pixels: &pixels::Pixels<'_>) -> Presenter {
        let device = pixels.device();
        let target_format = pixels.render_texture_format();
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("raypack present"),
            source: wgpu::ShaderSource::Wgsl(include_str!("../../shaders/present.wgsl").into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("raypack present"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: wgpu::BufferSize::new(std::mem::size_of::<Params>() as u64),
                    },
                    count: None,
                },
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("raypack present"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("raypack present"),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs_main"),
                buffers: &[],
                compilation_options: Default::default(),
            },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs_main"),
                targets: &[Some(wgpu::ColorTargetState {
                    format: target_format,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
                compilation_options: Default::default(),
            }),
            multiview_mask: None,
            cache: None,
        });
        let sampler = |label, filter| {
            device.create_sampler(&wgpu::SamplerDescriptor {
                label: Some(label),
                address_mode_u: wgpu::AddressMode::ClampToEdge,
                address_mode_v: wgpu::AddressMode::ClampToEdge,
                mag_filter: filter,
                min_filter: filter,
                ..Default::default()
            })
        };
        let nearest = sampler("raypack present nearest", wgpu::FilterMode::Nearest);
        let linear = sampler("raypack present linear", wgpu::FilterMode::Linear);
        let params = Params {
            exposure: 1.0,
            flags: FLAG_TONEMAP | if target_format.is_srgb() { 0 } else { FLAG_ENCODE_SRGB },
            _pad: [0.0; 2],
        };
        let uniform = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("raypack present params"),
            size: std::mem::size_of::<Params>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        pixels.queue().write_buffer(&uniform, 0, bytemuck::bytes_of(&params));
        let bind_groups = make_bind_groups(device, &layout, pixels.texture(), [&nearest, &linear], &uniform);
        let egui = egui_wgpu::Renderer::new(device, target_format, egui_wgpu::RendererOptions::default());
        Presenter { pipeline, layout, nearest, linear, uniform, bind_groups, params, target_format, egui }
    }

    /// Call after `Pixels::resize_buffer`, which replaces the texture.
    pub fn rebind(&mut self, pixels: &pixels::Pixels<'_>) {
        self.bind_groups = make_bind_groups(
            pixels.device(),
            &self.layout,
            pixels.texture(),
            [&self.nearest, &self.linear],
            &self.uniform,
        );
    }

    /// Updates the present parameters (a 16-byte write, only when they change).
    pub fn set_params(&mut self, queue: &wgpu::Queue, p: &PresentParams) {
        let flags = (self.params.flags & FLAG_ENCODE_SRGB) | if p.tonemap { FLAG_TONEMAP } else { 0 };
        let params = Params { exposure: p.exposure, flags, _pad: [0.0; 2] };
        if params != self.params {
            self.params = params;
            queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&params));
        }
    }

    /// Uploads egui's texture changes (fonts, plot images) before drawing.
    pub fn update_egui_textures(&mut self, pixels: &pixels::Pixels<'_>, delta: &egui::TexturesDelta) {
        for (id, image) in &delta.set {
            self.egui.update_texture(pixels.device(), pixels.queue(), *id, image);
        }
    }

    pub fn free_egui_textures(&mut self, delta: &egui::TexturesDelta) {
        for id in &delta.free {
            self.egui.free_texture(id);
        }
    }

    /// Records the present pass and the egui pass into `encoder`, drawing into `target`.
    pub fn encode(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        target: &wgpu::TextureView,
        upscale: Upscale,
        ui: Option<&EguiFrame>,
    ) {
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("raypack present"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: target,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: None,
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.pipeline);
            let group = match upscale {
                Upscale::Nearest => &self.bind_groups[0],
                Upscale::Linear => &self.bind_groups[1],
            };
            pass.set_bind_group(0, group, &[]);
            pass.draw(0..3, 0..1);
        }
        let Some(ui) = ui else { return };
        // Paint callbacks are not used, so update_buffers returns no extra command buffers.
        let extra = self.egui.update_buffers(device, queue, encoder, &ui.primitives, &ui.screen);
        debug_assert!(extra.is_empty());
        let mut pass = encoder
            .begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("raypack egui"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: target,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations { load: wgpu::LoadOp::Load, store: wgpu::StoreOp::Store },
                })],
                depth_stencil_attachment: None,
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            })
            .forget_lifetime();
        self.egui.render(&mut pass, &ui.primitives, &ui.screen);
    }

    /// Draws what the window shows (frame and overlay) into an offscreen
    /// texture and reads it back as RGBA8 (sRGB-encoded), for `--screenshot`.
    /// Blocks until the GPU is done; meant for the last frame only.
    pub fn capture(
        &mut self,
        pixels: &pixels::Pixels<'_>,
        size: [u32; 2],
        upscale: Upscale,
        ui: Option<&EguiFrame>,
    ) -> Result<image::RgbaImage, String> {
        let (device, queue) = (pixels.device(), pixels.queue());
        let [width, height] = size;
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("raypack screenshot"),
            size: wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: self.target_format,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let view = texture.create_view(&Default::default());
        let row = (width * 4).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("raypack screenshot readback"),
            size: u64::from(row) * u64::from(height),
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        let mut encoder = device.create_command_encoder(&Default::default());
        self.encode(device, queue, &mut encoder, &view, upscale, ui);
        encoder.copy_texture_to_buffer(
            texture.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: &buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row),
                    rows_per_image: Some(height),
                },
            },
            wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
        );
        queue.submit(Some(encoder.finish()));
        let (tx, rx) = std::sync::mpsc::channel();
        buffer.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| format!("waiting for the GPU: {e}"))?;
        rx.recv()
            .map_err(|_| "screenshot readback was dropped".to_string())?
            .map_err(|e| format!("mapping the screenshot buffer: {e}"))?;
        let bgra = matches!(self.target_format, wgpu::TextureFormat::Bgra8Unorm | wgpu::TextureFormat::Bgra8UnormSrgb);
        let rgba = matches!(self.target_format, wgpu::TextureFormat::Rgba8Unorm | wgpu::TextureFormat::Rgba8UnormSrgb);
        if !bgra && !rgba {
            return Err(format!("cannot read back surface format {:?}", self.target_format));
        }
        let mut out = Vec::with_capacity(width as usize * height as usize * 4);
        {
            let data = buffer.slice(..).get_mapped_range();
            for y in 0..height as usize {
                let start = y * row as usize;
                for px in data[start..start + width as usize * 4].chunks_exact(4) {
                    let [r, g, b] = if bgra { [px[2], px[1], px[0]] } else { [px[0], px[1], px[2]] };
                    out.extend_from_slice(&[r, g, b, 255]);
                }
            }
        }
        buffer.unmap();
        image::RgbaImage::from_raw(width, height, out).ok_or_else(|| "screenshot size mismatch".to_string())
    }
}

fn make_bind_groups(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
    texture: &wgpu::Texture,
    samplers: [&wgpu::Sampler; 2],
    uniform: &wgpu::Buffer,
) -> [wgpu::BindGroup; 2] {
    let view = texture.create_view(&Default::default());
    samplers.map(|sampler| {
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("raypack present"),
            layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: wgpu::BindingResource::TextureView(&view) },
                wgpu::BindGroupEntry { binding: 1, resource: wgpu::BindingResource::Sampler(sampler) },
                wgpu::BindGroupEntry { binding: 2, resource: uniform.as_entire_binding() },
            ],
        })
    })
}

//! raypack: an interactive real-time CPU ray tracer.
//!
//! Rays are traced through a two-level BVH (a TLAS over instances, a BLAS
//! per mesh) by a multithreaded tile renderer.
//!
//! ```no_run
//! use raypack::{accel::BuildSettings, render::{render, Frame, RenderSettings, World}, scene};
//!
//! let scene = scene::procedural::default_scene();
//! let world = World::new(scene, &BuildSettings::default());
//! let settings = RenderSettings { width: 320, height: 180, ..Default::default() };
//! let camera = world.scene.cameras[0].clone();
//! let mut frame = Frame::new(settings.width, settings.height);
//! let stats = render(&world, &camera, &settings, &mut frame);
//! println!("{}", stats.summary());
//! ```

// `!(x > 0.0)` is the NaN-rejecting test this crate relies on throughout.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod accel;
pub mod bench;
pub mod config;
pub mod exact;
pub mod geom;
pub mod panic;
pub mod rayfile;
pub mod reference;
pub mod render;
pub mod scene;
pub mod simd;

//! Embree 3 (Debian's `libembree-dev`, linked with `--features embree`)
//! as a [`Rival`] in `raypack bench`: the same scene, the same rays, the
//! same batches and thread pool.
//!
//! The scene: one triangle geometry per mesh, in its own scene, placed by
//! one `RTC_GEOMETRY_TYPE_INSTANCE` per raypack instance (geometry ID =
//! raypack's instance index), or, when raypack skips its TLAS (one identity
//! instance), the mesh's geometry directly in the top scene. Only the
//! instances raypack traces are built. Embree's defaults otherwise: no
//! `RTC_SCENE_FLAG_ROBUST`, no backface culling (checked), no filter
//! functions; the traced scene is built at `RTC_BUILD_QUALITY_HIGH`
//! (spatial splits), and build times are taken at HIGH and MEDIUM.
//!
//! Single mode calls `rtcIntersect1`/`rtcOccluded1` per ray; packet modes
//! `rtcIntersect4/8/16`/`rtcOccluded4/8/16`, filled from the batch: for a
//! tile laid out row by row, blocks of 2x2, 4x2 and 4x4 rays (as Embree's
//! tutorials render packets), else consecutive rays; lanes past the batch's
//! edge, and invalid rays, are masked off.

mod ffi;

use std::ffi::{c_int, CString};
use std::sync::Arc;
use std::time::{Duration, Instant};

use glam::Affine3A;

use super::Rival;
use crate::accel::{Hit, Ray};
use crate::render::World;
use ffi::*;

/// An Embree device (reference counted by Embree itself too: scenes keep it alive).
struct DeviceHandle(RTCDevice);

impl Drop for DeviceHandle {
    fn drop(&mut self) {
        // SAFETY: the handle came from rtcNewDevice and is released once.
        unsafe { rtcReleaseDevice(self.0) }
    }
}

// SAFETY: Embree devices may be used from any thread (the API is thread safe
// except for concurrent modification of one scene, which this wrapper does
// not do: scenes are built once and only traced after that).
unsafe impl Send for DeviceHandle {}
unsafe impl Sync for DeviceHandle {}

/// An Embree device.
#[derive(Clone)]
pub struct Device(Arc<DeviceHandle>);

impl Device {
    /// A device with Embree's default configuration, or with its build
    /// threads limited to `threads`.
    pub fn new(threads: Option<usize>) -> Result<Device, String> {
        let config = threads.map_or(String::new(), |n| format!("threads={n}"));
        let c = CString::new(config).expect("no NUL in the config");
        // SAFETY: `c` is a NUL-terminated string that outlives the call.
        let raw = unsafe { rtcNewDevice(c.as_ptr()) };
        if raw.is_null() {
            // SAFETY: rtcGetDeviceError accepts a null device (the last global error).
            let code = unsafe { rtcGetDeviceError(std::ptr::null_mut()) };
            return Err(format!("rtcNewDevice failed (RTCError {code})"));
        }
        Ok(Device(Arc::new(DeviceHandle(raw))))
    }

    fn raw(&self) -> RTCDevice {
        self.0 .0
    }

    fn property(&self, prop: c_int) -> isize {
        // SAFETY: a live device and a property of the RTCDeviceProperty enum.
        unsafe { rtcGetDeviceProperty(self.raw(), prop) }
    }

    /// "3.13.5", from `RTC_DEVICE_PROPERTY_VERSION`.
    pub fn version(&self) -> String {
        let v = self.property(RTC_DEVICE_PROPERTY_VERSION);
        format!("{}.{}.{}", v / 10000, v / 100 % 100, v % 100)
    }

    /// Whether 4-, 8- and 16-ray packets are traced natively (else Embree
    /// emulates them with narrower ones).
    pub fn native_packets(&self) -> [bool; 3] {
        [
            RTC_DEVICE_PROPERTY_NATIVE_RAY4_SUPPORTED,
            RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED,
            RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED,
        ]
        .map(|p| self.property(p) != 0)
    }

    /// Whether this Embree was compiled with backface culling.
    pub fn backface_culling(&self) -> bool {
        self.property(RTC_DEVICE_PROPERTY_BACKFACE_CULLING_ENABLED) != 0
    }

    /// "internal", "TBB" or "PPL".
    pub fn tasking_system(&self) -> &'static str {
        match self.property(RTC_DEVICE_PROPERTY_TASKING_SYSTEM) {
            0 => "internal",
            1 => "TBB",
            2 => "PPL",
            _ => "unknown",
        }
    }

    fn check(&self, what: &str) -> Result<(), String> {
        // SAFETY: a live device.
        match unsafe { rtcGetDeviceError(self.raw()) } {
            RTC_ERROR_NONE => Ok(()),
            code => Err(format!("Embree: {what} failed (RTCError {code})")),
        }
    }
}

/// Embree's build quality.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quality {
    Medium,
    /// With spatial splits.
    High,
}

impl Quality {
    fn raw(self) -> c_int {
        match self {
            Quality::Medium => RTC_BUILD_QUALITY_MEDIUM,
            Quality::High => RTC_BUILD_QUALITY_HIGH,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Quality::Medium => "MEDIUM",
            Quality::High => "HIGH",
        }
    }
}

/// A committed Embree scene of a raypack world.
pub struct Scene {
    device: Device,
    top: RTCScene,
    /// The per-mesh scenes the instances reference.
    children: Vec<RTCScene>,
    /// Wall time from the first geometry to the committed top scene.
    pub build_time: Duration,
}

// SAFETY: a committed scene is only read (rtcIntersect*/rtcOccluded*), which
// Embree allows from any number of threads at once; it is released once, on drop.
unsafe impl Send for Scene {}
unsafe impl Sync for Scene {}

impl Drop for Scene {
    fn drop(&mut self) {
        for &s in self.children.iter().chain([&self.top]) {
            // SAFETY: each scene came from rtcNewScene and is released once.
            unsafe { rtcReleaseScene(s) }
        }
    }
}

/// A triangle geometry of `mesh` (object space), committed.
fn triangle_geometry(device: &Device, mesh: &crate::scene::Mesh, quality: Quality) -> Result<RTCGeometry, String> {
    // SAFETY: a live device; the geometry type is RTC_GEOMETRY_TYPE_TRIANGLE.
    let geom = unsafe { rtcNewGeometry(device.raw(), RTC_GEOMETRY_TYPE_TRIANGLE) };
    device.check("rtcNewGeometry")?;
    let (nv, nt) = (mesh.positions.len(), mesh.triangles.len());
    // SAFETY: Embree allocates the buffers (with the padding its SIMD loads
    // need) for `nv` FLOAT3 and `nt` UINT3 items of 12 bytes; exactly that
    // many are written, before the geometry is committed.
    unsafe {
        let v = rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 12, nv) as *mut f32;
        let i = rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 12, nt) as *mut u32;
        device.check("rtcSetNewGeometryBuffer")?;
        let vs = std::slice::from_raw_parts_mut(v, 3 * nv);
        for (dst, p) in vs.chunks_exact_mut(3).zip(&mesh.positions) {
            dst.copy_from_slice(&p.to_array());
        }
        let is = std::slice::from_raw_parts_mut(i, 3 * nt);
        for (dst, t) in is.chunks_exact_mut(3).zip(&mesh.triangles) {
            dst.copy_from_slice(t);
        }
        rtcSetGeometryBuildQuality(geom, quality.raw());
        rtcCommitGeometry(geom);
    }
    device.check("rtcCommitGeometry")?;
    Ok(geom)
}

/// `transform` as `RTC_FORMAT_FLOAT3X4_COLUMN_MAJOR`: the three columns of
/// the linear part, then the translation.
fn column_major_3x4(transform: &Affine3A) -> [f32; 12] {
    let m = transform.matrix3;
    let t = transform.translation;
    [
        m.x_axis.x, m.x_axis.y, m.x_axis.z, m.y_axis.x, m.y_axis.y, m.y_axis.z, m.z_axis.x, m.z_axis.y, m.z_axis.z,
        t.x, t.y, t.z,
    ]
}

impl Scene {
    /// Builds the instances raypack traces in `world` (see the module doc).
    pub fn build(device: &Device, world: &World, quality: Quality) -> Result<Scene, String> {
        let start = Instant::now();
        let new_scene = || -> Result<RTCScene, String> {
            // SAFETY: a live device.
            let s = unsafe { rtcNewScene(device.raw()) };
            device.check("rtcNewScene")?;
            // SAFETY: a fresh scene; flags and quality are valid enum values.
            unsafe {
                rtcSetSceneFlags(s, RTC_SCENE_FLAG_NONE);
                rtcSetSceneBuildQuality(s, quality.raw());
            }
            Ok(s)
        };
        let (scene, accel) = (&world.scene, &world.accel);
        let mut out =
            Scene { device: device.clone(), top: new_scene()?, children: Vec::new(), build_time: Duration::ZERO };
        if let Some(i) = accel.lone_instance {
            let mesh = &scene.meshes[scene.instances[i as usize].mesh as usize];
            let geom = triangle_geometry(device, mesh, quality)?;
            // SAFETY: live scene and committed geometry; the scene holds its own reference.
            unsafe {
                rtcAttachGeometryByID(out.top, geom, i);
                rtcReleaseGeometry(geom);
            }
            device.check("rtcAttachGeometryByID")?;
        } else {
            // One scene per mesh that a traced instance uses.
            let mut mesh_scene: Vec<Option<RTCScene>> = vec![None; scene.meshes.len()];
            for &i in &accel.tlas.instance_ids {
                let inst = &scene.instances[i as usize];
                let child = match mesh_scene[inst.mesh as usize] {
                    Some(s) => s,
                    None => {
                        let s = new_scene()?;
                        out.children.push(s);
                        let geom = triangle_geometry(device, &scene.meshes[inst.mesh as usize], quality)?;
                        // SAFETY: live scene and committed geometry.
                        unsafe {
                            rtcAttachGeometryByID(s, geom, 0);
                            rtcReleaseGeometry(geom);
                            rtcCommitScene(s);
                        }
                        device.check("rtcCommitScene (mesh)")?;
                        mesh_scene[inst.mesh as usize] = Some(s);
                        s
                    }
                };
                let xfm = column_major_3x4(&inst.transform);
                // SAFETY: a live device and committed child scene; `xfm` is
                // 12 floats as RTC_FORMAT_FLOAT3X4_COLUMN_MAJOR requires, copied by Embree.
                unsafe {
                    let geom = rtcNewGeometry(device.raw(), RTC_GEOMETRY_TYPE_INSTANCE);
                    rtcSetGeometryInstancedScene(geom, child);
                    rtcSetGeometryTransform(geom, 0, RTC_FORMAT_FLOAT3X4_COLUMN_MAJOR, xfm.as_ptr().cast());
                    rtcCommitGeometry(geom);
                    rtcAttachGeometryByID(out.top, geom, i);
                    rtcReleaseGeometry(geom);
                }
                device.check("instance geometry")?;
            }
        }
        // SAFETY: a live scene whose geometries are all committed.
        unsafe { rtcCommitScene(out.top) };
        device.check("rtcCommitScene")?;
        out.build_time = start.elapsed();
        Ok(out)
    }

    /// Closest hits of `rays`, `mode` as [`Embree::MODES`] (0: single, then
    /// packets of 4, 8, 16).
    pub fn closest(&self, mode: usize, rays: &[Ray], tile_width: u32, hits: &mut [Hit]) {
        match mode {
            0 => {
                let mut ctx = RTCIntersectContext::default();
                for (r, h) in rays.iter().zip(hits.iter_mut()) {
                    *h = Hit::MISS;
                    if r.is_valid() {
                        let mut rh = RTCRayHit { ray: rtc_ray(r), hit: RTCHit::default() };
                        rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
                        rh.hit.instID = [RTC_INVALID_GEOMETRY_ID; RTC_MAX_INSTANCE_LEVEL_COUNT];
                        // SAFETY: a committed scene, an initialised context and ray/hit, aligned by type.
                        unsafe { rtcIntersect1(self.top, &mut ctx, &mut rh) };
                        if rh.hit.geomID != RTC_INVALID_GEOMETRY_ID {
                            *h =
                                hit_of(rh.ray.tfar, rh.hit.u, rh.hit.v, rh.hit.primID, rh.hit.geomID, rh.hit.instID[0]);
                        }
                    }
                }
            }
            1 => closest4(self.top, rays, tile_width, hits),
            2 => closest8(self.top, rays, tile_width, hits),
            _ => closest16(self.top, rays, tile_width, hits),
        }
    }

    /// Occlusion of `rays`, modes as for [`Scene::closest`].
    pub fn occluded(&self, mode: usize, rays: &[Ray], tile_width: u32, occluded: &mut [bool]) {
        match mode {
            0 => {
                let mut ctx = RTCIntersectContext::default();
                for (r, o) in rays.iter().zip(occluded.iter_mut()) {
                    *o = false;
                    if r.is_valid() {
                        let mut ray = rtc_ray(r);
                        // SAFETY: a committed scene, an initialised context and ray, aligned by type.
                        unsafe { rtcOccluded1(self.top, &mut ctx, &mut ray) };
                        // Embree sets tfar to -inf on a hit.
                        *o = ray.tfar == f32::NEG_INFINITY;
                    }
                }
            }
            1 => occluded4(self.top, rays, tile_width, occluded),
            2 => occluded8(self.top, rays, tile_width, occluded),
            _ => occluded16(self.top, rays, tile_width, occluded),
        }
    }

    pub fn device(&self) -> &Device {
        &self.device
    }
}

fn rtc_ray(r: &Ray) -> RTCRay {
    RTCRay {
        org_x: r.origin.x,
        org_y: r.origin.y,
        org_z: r.origin.z,
        tnear: r.tmin,
        dir_x: r.dir.x,
        dir_y: r.dir.y,
        dir_z: r.dir.z,
        time: 0.0,
        tfar: r.tmax,
        mask: u32::MAX,
        id: 0,
        flags: 0,
    }
}

/// A raypack hit from Embree's: the instance is the top-level geometry ID
/// (instance geometry, or the flattened lone instance's triangles).
fn hit_of(t: f32, u: f32, v: f32, prim: u32, geom: u32, inst: u32) -> Hit {
    let instance = if inst != RTC_INVALID_GEOMETRY_ID { inst } else { geom };
    Hit { t, instance, primitive: prim, u, v }
}

/// The lanes of each packet of `n` rays over a batch of `len` rays: for a
/// tile `tile_width` wide laid out row by row, `w` x `h` blocks, else runs
/// of consecutive rays; `usize::MAX` marks an empty lane.
fn packets<const N: usize>(len: usize, tile_width: u32, w: usize) -> Vec<[usize; N]> {
    let tw = tile_width as usize;
    let mut out = Vec::with_capacity(len.div_ceil(N));
    if tw > 0 && len.is_multiple_of(tw) {
        let (th, h) = (len / tw, N / w);
        for by in (0..th).step_by(h) {
            for bx in (0..tw).step_by(w) {
                out.push(std::array::from_fn(|k| {
                    let (x, y) = (bx + k % w, by + k / w);
                    if x < tw && y < th {
                        y * tw + x
                    } else {
                        usize::MAX
                    }
                }));
            }
        }
    } else {
        for s in (0..len).step_by(N) {
            out.push(std::array::from_fn(|k| if s + k < len { s + k } else { usize::MAX }));
        }
    }
    out
}

/// The valid mask of a packet, aligned as the packet (Embree loads it as a vector).
#[repr(C, align(64))]
struct Valid<const N: usize>([c_int; N]);

/// `closestN`/`occludedN` for one packet width `N` (block `W` wide).
macro_rules! packet_kernels {
    ($closest:ident, $occluded:ident, $rayhit:ident, $ray:ident, $hit:ident, $isect:ident, $occl:ident, $n:literal, $w:literal) => {
        fn $closest(scene: RTCScene, rays: &[Ray], tile_width: u32, hits: &mut [Hit]) {
            let mut ctx = RTCIntersectContext::default();
            for lanes in packets::<$n>(rays.len(), tile_width, $w) {
                let mut valid = Valid([0; $n]);
                let mut rh = $rayhit { ray: $ray::default(), hit: $hit::default() };
                for (k, &i) in lanes.iter().enumerate() {
                    if i == usize::MAX {
                        continue;
                    }
                    hits[i] = Hit::MISS;
                    let r = &rays[i];
                    if !r.is_valid() {
                        continue;
                    }
                    valid.0[k] = -1;
                    let p = &mut rh.ray;
                    (p.org_x[k], p.org_y[k], p.org_z[k], p.tnear[k]) = (r.origin.x, r.origin.y, r.origin.z, r.tmin);
                    (p.dir_x[k], p.dir_y[k], p.dir_z[k], p.tfar[k]) = (r.dir.x, r.dir.y, r.dir.z, r.tmax);
                    (p.mask[k], p.id[k]) = (u32::MAX, k as u32);
                    rh.hit.geomID[k] = RTC_INVALID_GEOMETRY_ID;
                    rh.hit.instID[0][k] = RTC_INVALID_GEOMETRY_ID;
                }
                if valid.0.iter().all(|&v| v == 0) {
                    continue;
                }
                // SAFETY: a committed scene, an initialised context, and a
                // packet and mask aligned as the header requires (by type);
                // inactive lanes are masked off.
                unsafe { $isect(valid.0.as_ptr(), scene, &mut ctx, &mut rh) };
                for (k, &i) in lanes.iter().enumerate() {
                    if valid.0[k] != 0 && rh.hit.geomID[k] != RTC_INVALID_GEOMETRY_ID {
                        let h = &rh.hit;
                        hits[i] = hit_of(rh.ray.tfar[k], h.u[k], h.v[k], h.primID[k], h.geomID[k], h.instID[0][k]);
                    }
                }
            }
        }

        fn $occluded(scene: RTCScene, rays: &[Ray], tile_width: u32, occluded: &mut [bool]) {
            let mut ctx = RTCIntersectContext::default();
            for lanes in packets::<$n>(rays.len(), tile_width, $w) {
                let mut valid = Valid([0; $n]);
                let mut p = $ray::default();
                for (k, &i) in lanes.iter().enumerate() {
                    if i == usize::MAX {
                        continue;
                    }
                    occluded[i] = false;
                    let r = &rays[i];
                    if !r.is_valid() {
                        continue;
                    }
                    valid.0[k] = -1;
                    (p.org_x[k], p.org_y[k], p.org_z[k], p.tnear[k]) = (r.origin.x, r.origin.y, r.origin.z, r.tmin);
                    (p.dir_x[k], p.dir_y[k], p.dir_z[k], p.tfar[k]) = (r.dir.x, r.dir.y, r.dir.z, r.tmax);
                    (p.mask[k], p.id[k]) = (u32::MAX, k as u32);
                }
                if valid.0.iter().all(|&v| v == 0) {
                    continue;
                }
                // SAFETY: as for the closest-hit packet above.
                unsafe { $occl(valid.0.as_ptr(), scene, &mut ctx, &mut p) };
                for (k, &i) in lanes.iter().enumerate() {
                    if valid.0[k] != 0 {
                        occluded[i] = p.tfar[k] == f32::NEG_INFINITY;
                    }
                }
            }
        }
    };
}

packet_kernels!(closest4, occluded4, RTCRayHit4, RTCRay4, RTCHit4, rtcIntersect4, rtcOccluded4, 4, 2);
packet_kernels!(closest8, occluded8, RTCRayHit8, RTCRay8, RTCHit8, rtcIntersect8, rtcOccluded8, 8, 4);
packet_kernels!(closest16, occluded16, RTCRayHit16, RTCRay16, RTCHit16, rtcIntersect16, rtcOccluded16, 16, 4);

/// Embree as the benchmark's rival: a HIGH-quality scene of the world.
pub struct Embree {
    scene: Scene,
}

impl Embree {
    /// Modes, as indexed by [`Scene::closest`].
    pub const MODES: [&'static str; 4] = ["single", "packet4", "packet8", "packet16"];

    /// Builds `world` at HIGH quality on a default device. Fails if the
    /// library was compiled with backface culling (hits would not compare).
    pub fn new(world: &World) -> Result<Embree, String> {
        let device = Device::new(None)?;
        if device.backface_culling() {
            return Err("this Embree was compiled with backface culling; raypack's triangles are double-sided".into());
        }
        Ok(Embree { scene: Scene::build(&device, world, Quality::High)? })
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }
}

impl Rival for Embree {
    fn name(&self) -> &str {
        "embree"
    }

    fn modes(&self) -> Vec<String> {
        Embree::MODES.iter().map(|m| m.to_string()).collect()
    }

    fn closest(&self, mode: usize, rays: &[Ray], tile_width: u32, hits: &mut [Hit]) {
        self.scene.closest(mode, rays, tile_width, hits)
    }

    fn occluded(&self, mode: usize, rays: &[Ray], tile_width: u32, occluded: &mut [bool]) {
        self.scene.occluded(mode, rays, tile_width, occluded)
    }

    fn time_builds(&self, world: &World, threads: usize) -> Vec<(String, Duration)> {
        let device = match Device::new(Some(threads)) {
            Ok(d) => d,
            Err(e) => {
                log::warn!("{e}");
                return Vec::new();
            }
        };
        [Quality::High, Quality::Medium]
            .into_iter()
            .filter_map(|q| match Scene::build(&device, world, q) {
                Ok(s) => Some((format!("embree {}", q.name()), s.build_time)),
                Err(e) => {
                    log::warn!("{e}");
                    None
                }
            })
            .collect()
    }

    fn describe(&self) -> Vec<(String, String)> {
        let d = self.scene.device();
        let native = d.native_packets();
        vec![
            ("embree version".into(), d.version()),
            (
                "embree native packets".into(),
                [4, 8, 16]
                    .iter()
                    .zip(native)
                    .map(|(n, y)| format!("{n}:{}", if y { "yes" } else { "no" }))
                    .collect::<Vec<_>>()
                    .join(" "),
            ),
            ("embree tasking".into(), d.tasking_system().into()),
            ("embree scene".into(), "build quality HIGH, flags NONE (not robust), no backface culling".into()),
        ]
    }
}

//! The part of Embree 3's C API (`/usr/include/embree3/rtcore_*.h`, 3.13.5)
//! the benchmark uses, declared by hand. Layouts follow the headers with
//! `RTC_MAX_INSTANCE_LEVEL_COUNT 1` and `RTC_MIN_WIDTH 0` (rtcore_config.h),
//! which is how Debian's libembree3 is built; the size checks at the end
//! pin them.

#![allow(non_camel_case_types, non_snake_case, dead_code)]

use std::ffi::{c_char, c_int, c_uint, c_void};

/// `RTCDevice`, `RTCScene`, `RTCGeometry`: opaque handles.
pub type RTCDevice = *mut c_void;
pub type RTCScene = *mut c_void;
pub type RTCGeometry = *mut c_void;

/// `RTC_INVALID_GEOMETRY_ID` (rtcore_common.h).
pub const RTC_INVALID_GEOMETRY_ID: c_uint = u32::MAX;
/// rtcore_config.h.
pub const RTC_MAX_INSTANCE_LEVEL_COUNT: usize = 1;

// enum RTCFormat (rtcore_common.h)
pub const RTC_FORMAT_UINT3: c_int = 0x5003;
pub const RTC_FORMAT_FLOAT3: c_int = 0x9003;
pub const RTC_FORMAT_FLOAT3X4_COLUMN_MAJOR: c_int = 0x9234;

// enum RTCBuildQuality (rtcore_common.h)
pub const RTC_BUILD_QUALITY_LOW: c_int = 0;
pub const RTC_BUILD_QUALITY_MEDIUM: c_int = 1;
pub const RTC_BUILD_QUALITY_HIGH: c_int = 2;

// enum RTCIntersectContextFlags (rtcore_common.h)
pub const RTC_INTERSECT_CONTEXT_FLAG_INCOHERENT: c_int = 0;
pub const RTC_INTERSECT_CONTEXT_FLAG_COHERENT: c_int = 1;

// enum RTCSceneFlags (rtcore_scene.h)
pub const RTC_SCENE_FLAG_NONE: c_int = 0;
pub const RTC_SCENE_FLAG_ROBUST: c_int = 1 << 2;

// enum RTCGeometryType (rtcore_geometry.h)
pub const RTC_GEOMETRY_TYPE_TRIANGLE: c_int = 0;
pub const RTC_GEOMETRY_TYPE_INSTANCE: c_int = 121;

// enum RTCBufferType (rtcore_buffer.h)
pub const RTC_BUFFER_TYPE_INDEX: c_int = 0;
pub const RTC_BUFFER_TYPE_VERTEX: c_int = 1;

// enum RTCDeviceProperty (rtcore_device.h)
pub const RTC_DEVICE_PROPERTY_VERSION: c_int = 0;
pub const RTC_DEVICE_PROPERTY_NATIVE_RAY4_SUPPORTED: c_int = 32;
pub const RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED: c_int = 33;
pub const RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED: c_int = 34;
pub const RTC_DEVICE_PROPERTY_BACKFACE_CULLING_ENABLED: c_int = 65;
pub const RTC_DEVICE_PROPERTY_TASKING_SYSTEM: c_int = 128;

// enum RTCError (rtcore_device.h)
pub const RTC_ERROR_NONE: c_int = 0;

/// `RTCFilterFunctionN`; the benchmark never sets one.
pub type RTCFilterFunctionN = Option<unsafe extern "C" fn(args: *const c_void)>;

/// `struct RTCIntersectContext` (rtcore_common.h): no `instStackSize`
/// (instance level count 1) and no `minWidthDistanceFactor` (min width 0).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct RTCIntersectContext {
    pub flags: c_int,
    pub filter: RTCFilterFunctionN,
    pub instID: [c_uint; RTC_MAX_INSTANCE_LEVEL_COUNT],
}

/// `rtcInitIntersectContext`, an inline function of rtcore_common.h.
impl Default for RTCIntersectContext {
    fn default() -> RTCIntersectContext {
        RTCIntersectContext {
            flags: RTC_INTERSECT_CONTEXT_FLAG_INCOHERENT,
            filter: None,
            instID: [RTC_INVALID_GEOMETRY_ID; RTC_MAX_INSTANCE_LEVEL_COUNT],
        }
    }
}

/// `struct RTCRay` (rtcore_ray.h), 16-byte aligned.
#[repr(C, align(16))]
#[derive(Clone, Copy, Debug, Default)]
pub struct RTCRay {
    pub org_x: f32,
    pub org_y: f32,
    pub org_z: f32,
    pub tnear: f32,
    pub dir_x: f32,
    pub dir_y: f32,
    pub dir_z: f32,
    pub time: f32,
    pub tfar: f32,
    pub mask: c_uint,
    pub id: c_uint,
    pub flags: c_uint,
}

/// `struct RTCHit` (rtcore_ray.h), 16-byte aligned.
#[repr(C, align(16))]
#[derive(Clone, Copy, Debug, Default)]
pub struct RTCHit {
    pub Ng_x: f32,
    pub Ng_y: f32,
    pub Ng_z: f32,
    pub u: f32,
    pub v: f32,
    pub primID: c_uint,
    pub geomID: c_uint,
    pub instID: [c_uint; RTC_MAX_INSTANCE_LEVEL_COUNT],
}

/// `struct RTCRayHit` (rtcore_ray.h).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct RTCRayHit {
    pub ray: RTCRay,
    pub hit: RTCHit,
}

/// `RTCRayN`/`RTCHitN`/`RTCRayHitN` for N = 4, 8, 16: the same fields as
/// arrays, aligned to the packet's vector width (`RTC_ALIGN(16/32/64)`).
macro_rules! packet {
    ($ray:ident, $hit:ident, $rayhit:ident, $n:literal, $align:literal) => {
        #[doc = concat!("`struct ", stringify!($ray), "` (rtcore_ray.h).")]
        #[repr(C, align($align))]
        #[derive(Clone, Copy, Debug, Default)]
        pub struct $ray {
            pub org_x: [f32; $n],
            pub org_y: [f32; $n],
            pub org_z: [f32; $n],
            pub tnear: [f32; $n],
            pub dir_x: [f32; $n],
            pub dir_y: [f32; $n],
            pub dir_z: [f32; $n],
            pub time: [f32; $n],
            pub tfar: [f32; $n],
            pub mask: [c_uint; $n],
            pub id: [c_uint; $n],
            pub flags: [c_uint; $n],
        }

        #[doc = concat!("`struct ", stringify!($hit), "` (rtcore_ray.h).")]
        #[repr(C, align($align))]
        #[derive(Clone, Copy, Debug, Default)]
        pub struct $hit {
            pub Ng_x: [f32; $n],
            pub Ng_y: [f32; $n],
            pub Ng_z: [f32; $n],
            pub u: [f32; $n],
            pub v: [f32; $n],
            pub primID: [c_uint; $n],
            pub geomID: [c_uint; $n],
            pub instID: [[c_uint; $n]; RTC_MAX_INSTANCE_LEVEL_COUNT],
        }

        #[doc = concat!("`struct ", stringify!($rayhit), "` (rtcore_ray.h).")]
        #[repr(C)]
        #[derive(Clone, Copy, Debug)]
        pub struct $rayhit {
            pub ray: $ray,
            pub hit: $hit,
        }
    };
}

packet!(RTCRay4, RTCHit4, RTCRayHit4, 4, 16);
packet!(RTCRay8, RTCHit8, RTCRayHit8, 8, 32);
packet!(RTCRay16, RTCHit16, RTCRayHit16, 16, 64);

// Sizes and alignments as a C compiler lays the header's structs out.
const _: () = {
    use std::mem::{align_of, size_of};
    assert!(size_of::<RTCIntersectContext>() == 24 && align_of::<RTCIntersectContext>() == 8);
    assert!(size_of::<RTCRay>() == 48 && align_of::<RTCRay>() == 16);
    assert!(size_of::<RTCHit>() == 32 && align_of::<RTCHit>() == 16);
    assert!(size_of::<RTCRayHit>() == 80);
    assert!(size_of::<RTCRay4>() == 192 && align_of::<RTCRay4>() == 16);
    assert!(size_of::<RTCHit4>() == 128);
    assert!(size_of::<RTCRayHit4>() == 320);
    assert!(size_of::<RTCRay8>() == 384 && align_of::<RTCRay8>() == 32);
    assert!(size_of::<RTCHit8>() == 256);
    assert!(size_of::<RTCRayHit8>() == 640);
    assert!(size_of::<RTCRay16>() == 768 && align_of::<RTCRay16>() == 64);
    assert!(size_of::<RTCHit16>() == 512);
    assert!(size_of::<RTCRayHit16>() == 1280);
};

#[link(name = "embree3")]
extern "C" {
    // rtcore_device.h
    pub fn rtcNewDevice(config: *const c_char) -> RTCDevice;
    pub fn rtcReleaseDevice(device: RTCDevice);
    pub fn rtcGetDeviceProperty(device: RTCDevice, prop: c_int) -> isize;
    pub fn rtcGetDeviceError(device: RTCDevice) -> c_int;

    // rtcore_scene.h
    pub fn rtcNewScene(device: RTCDevice) -> RTCScene;
    pub fn rtcReleaseScene(scene: RTCScene);
    pub fn rtcAttachGeometryByID(scene: RTCScene, geometry: RTCGeometry, geomID: c_uint);
    pub fn rtcCommitScene(scene: RTCScene);
    pub fn rtcSetSceneBuildQuality(scene: RTCScene, quality: c_int);
    pub fn rtcSetSceneFlags(scene: RTCScene, flags: c_int);
    pub fn rtcIntersect1(scene: RTCScene, context: *mut RTCIntersectContext, rayhit: *mut RTCRayHit);
    pub fn rtcIntersect4(
        valid: *const c_int,
        scene: RTCScene,
        context: *mut RTCIntersectContext,
        rayhit: *mut RTCRayHit4,
    );
    pub fn rtcIntersect8(
        valid: *const c_int,
        scene: RTCScene,
        context: *mut RTCIntersectContext,
        rayhit: *mut RTCRayHit8,
    );
    pub fn rtcIntersect16(
        valid: *const c_int,
        scene: RTCScene,
        context: *mut RTCIntersectContext,
        rayhit: *mut RTCRayHit16,
    );
    pub fn rtcOccluded1(scene: RTCScene, context: *mut RTCIntersectContext, ray: *mut RTCRay);
    pub fn rtcOccluded4(valid: *const c_int, scene: RTCScene, context: *mut RTCIntersectContext, ray: *mut RTCRay4);
    pub fn rtcOccluded8(valid: *const c_int, scene: RTCScene, context: *mut RTCIntersectContext, ray: *mut RTCRay8);
    pub fn rtcOccluded16(valid: *const c_int, scene: RTCScene, context: *mut RTCIntersectContext, ray: *mut RTCRay16);

    // rtcore_geometry.h
    pub fn rtcNewGeometry(device: RTCDevice, kind: c_int) -> RTCGeometry;
    pub fn rtcReleaseGeometry(geometry: RTCGeometry);
    pub fn rtcCommitGeometry(geometry: RTCGeometry);
    pub fn rtcSetGeometryBuildQuality(geometry: RTCGeometry, quality: c_int);
    pub fn rtcSetNewGeometryBuffer(
        geometry: RTCGeometry,
        kind: c_int,
        slot: c_uint,
        format: c_int,
        byteStride: usize,
        itemCount: usize,
    ) -> *mut c_void;
    pub fn rtcSetGeometryInstancedScene(geometry: RTCGeometry, scene: RTCScene);
    pub fn rtcSetGeometryTransform(geometry: RTCGeometry, timeStep: c_uint, format: c_int, xfm: *const c_void);
}

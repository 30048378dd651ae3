//! A small ray tracer for a few dozen solids over a ground plane: analytic ray-solid hits, Lambert
//! shading under one directional light with a sky fill, hard shadows on the ground, a grid on
//! the ground fading into the haze, 2x2 supersampling. A robot is some sixty solids; spheres
//! around each and around all keep most rays to a dot product or two.

use nalgebra::{Isometry3, Point3, Vector3};

use crate::Image;

/// A solid in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Solid {
    Sphere {
        centre: Point3<f64>,
        radius: f64,
    },
    /// All points within `radius` of the segment `a`-`b`.
    Capsule {
        a: Point3<f64>,
        b: Point3<f64>,
        radius: f64,
    },
    /// A box of `half_extents` about its frame `pose`.
    Cuboid {
        pose: Isometry3<f64>,
        half_extents: Vector3<f64>,
    },
}

/// A solid and its colour (linear RGB in 0-1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Primitive {
    pub solid: Solid,
    pub color: [f64; 3],
}

/// A pinhole camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub eye: Point3<f64>,
    forward: Vector3<f64>,
    right: Vector3<f64>,
    up: Vector3<f64>,
    /// Tangent of half the vertical field of view.
    tan_half: f64,
    pub width: u32,
    pub height: u32,
}

/// Vertical field of view of [`Camera::orbit`], degrees: a normal lens, little distortion.
pub const FIELD_OF_VIEW_DEG: f64 = 35.0;

impl Camera {
    /// A camera at `eye` looking at `target`, z up.
    pub fn looking_at(
        eye: Point3<f64>,
        target: Point3<f64>,
        fov_y_deg: f64,
        width: u32,
        height: u32,
    ) -> Camera {
        let forward = (target - eye)
            .try_normalize(1e-12)
            .unwrap_or_else(Vector3::x);
        let right = forward
            .cross(&Vector3::z())
            .try_normalize(1e-9)
            .unwrap_or_else(Vector3::y);
        let up = right.cross(&forward);
        Camera {
            eye,
            forward,
            right,
            up,
            tan_half: (0.5 * fov_y_deg.to_radians()).tan(),
            width: width.max(1),
            height: height.max(1),
        }
    }

    /// A camera `distance` from `target`, seen from azimuth `azimuth` (radians from +x, counter-
    /// clockwise) and raised `elevation` radians, with [`FIELD_OF_VIEW_DEG`].
    pub fn orbit(
        target: Point3<f64>,
        azimuth: f64,
        distance: f64,
        elevation: f64,
        width: u32,
        height: u32,
    ) -> Camera {
        let dir = Vector3::new(
            azimuth.cos() * elevation.cos(),
            azimuth.sin() * elevation.cos(),
            elevation.sin(),
        );
        Camera::looking_at(
            target + distance * dir,
            target,
            FIELD_OF_VIEW_DEG,
            width,
            height,
        )
    }

    /// The camera's right-hand axis (left to right on the picture).
    pub fn right(&self) -> Vector3<f64> {
        self.right
    }

    /// The ray through pixel coordinates (`x`, `y`) (0 at the top-left corner).
    fn ray(&self, x: f64, y: f64) -> Vector3<f64> {
        let aspect = f64::from(self.width) / f64::from(self.height);
        let u = (2.0 * x / f64::from(self.width) - 1.0) * self.tan_half * aspect;
        let v = (1.0 - 2.0 * y / f64::from(self.height)) * self.tan_half;
        (self.forward + u * self.right + v * self.up).normalize()
    }

    /// Where a world point lands on the picture, in pixels, or `None` behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        let d = p - self.eye;
        let z = d.dot(&self.forward);
        if z <= 1e-9 {
            return None;
        }
        let aspect = f64::from(self.width) / f64::from(self.height);
        let u = d.dot(&self.right) / (z * self.tan_half * aspect);
        let v = d.dot(&self.up) / (z * self.tan_half);
        Some((
            0.5 * (u + 1.0) * f64::from(self.width),
            0.5 * (1.0 - v) * f64::from(self.height),
        ))
    }
}

/// The world around the solids: a ground plane at z = 0 with a grid, the light, the sky.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stage {
    pub ground: bool,
    /// Spacing of the grid's lines, metres.
    pub grid_m: f64,
    /// Towards the light (need not be unit length).
    pub light: Vector3<f64>,
    /// Distance at which the ground has faded half-way into the sky, metres.
    pub haze_m: f64,
}

impl Default for Stage {
    fn default() -> Stage {
        Stage {
            ground: true,
            grid_m: 0.5,
            light: Vector3::new(0.4, 0.3, 1.0),
            haze_m: 12.0,
        }
    }
}

const SKY_TOP: [f64; 3] = [0.78, 0.86, 0.95];
const SKY_HORIZON: [f64; 3] = [0.97, 0.97, 0.98];
const GROUND: [f64; 3] = [0.86, 0.85, 0.82];
const GRID: [f64; 3] = [0.55, 0.56, 0.58];
const AMBIENT: f64 = 0.35;

/// The nearest positive hit of the ray `o + t d` (`d` unit) with `solid`: distance and normal.
fn hit(solid: &Solid, o: &Point3<f64>, d: &Vector3<f64>) -> Option<(f64, Vector3<f64>)> {
    match *solid {
        // From inside (entry 0) or behind, no hit.
        Solid::Sphere { centre, radius } => sphere_entry(&centre, radius, o, d)
            .filter(|t| *t > 1e-9)
            .map(|t| (t, (o + t * d - centre) / radius)),
        Solid::Capsule { a, b, radius } => {
            let ba = b - a;
            let oa = o - a;
            let baba = ba.norm_squared();
            if baba < 1e-18 {
                return hit(&Solid::Sphere { centre: a, radius }, o, d);
            }
            let bard = ba.dot(d);
            let baoa = ba.dot(&oa);
            let rdoa = d.dot(&oa);
            let qa = baba - bard * bard;
            let qb = baba * rdoa - baoa * bard;
            let qc = baba * oa.norm_squared() - baoa * baoa - radius * radius * baba;
            let h = qb * qb - qa * qc;
            let mut best: Option<f64> = None;
            if h >= 0.0 && qa > 1e-12 {
                let t = (-qb - h.sqrt()) / qa;
                let y = baoa + t * bard;
                if t > 1e-9 && y > 0.0 && y < baba {
                    best = Some(t);
                }
            }
            if best.is_none() {
                // The caps: the nearer end's sphere.
                for end in [a, b] {
                    if let Some((t, _)) = hit(
                        &Solid::Sphere {
                            centre: end,
                            radius,
                        },
                        o,
                        d,
                    ) && best.is_none_or(|s| t < s)
                    {
                        best = Some(t);
                    }
                }
            }
            best.map(|t| {
                let p = o + t * d;
                let s = ((p - a).dot(&ba) / baba).clamp(0.0, 1.0);
                (t, (p - (a + s * ba)) / radius)
            })
        }
        Solid::Cuboid { pose, half_extents } => {
            let lo = pose.inverse_transform_point(o);
            let ld = pose.inverse_transform_vector(d);
            let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
            let mut axis = 0;
            for i in 0..3 {
                if ld[i].abs() < 1e-15 {
                    if lo[i].abs() > half_extents[i] {
                        return None;
                    }
                    continue;
                }
                let (mut a, mut b) = (
                    (-half_extents[i] - lo[i]) / ld[i],
                    (half_extents[i] - lo[i]) / ld[i],
                );
                if a > b {
                    std::mem::swap(&mut a, &mut b);
                }
                if a > t0 {
                    t0 = a;
                    axis = i;
                }
                t1 = t1.min(b);
            }
            if t0 > t1 || t0 <= 1e-9 {
                return None;
            }
            let mut n = Vector3::zeros();
            n[axis] = -ld[axis].signum();
            Some((t0, pose.transform_vector(&n)))
        }
    }
}

/// A sphere holding `solid`: centre and radius.
fn enclosing(solid: &Solid) -> (Point3<f64>, f64) {
    match *solid {
        Solid::Sphere { centre, radius } => (centre, radius),
        Solid::Capsule { a, b, radius } => (
            Point3::from(0.5 * (a.coords + b.coords)),
            0.5 * (b - a).norm() + radius,
        ),
        Solid::Cuboid { pose, half_extents } => {
            (Point3::from(pose.translation.vector), half_extents.norm())
        }
    }
}

/// Where a ray enters the sphere (`centre`, `radius`), if it meets it ahead (0 from inside).
fn sphere_entry(
    centre: &Point3<f64>,
    radius: f64,
    o: &Point3<f64>,
    d: &Vector3<f64>,
) -> Option<f64> {
    let oc = o - centre;
    let b = oc.dot(d);
    let h = b * b - (oc.norm_squared() - radius * radius);
    if h < 0.0 {
        return None;
    }
    let h = h.sqrt();
    (-b + h >= 0.0).then(|| (-b - h).max(0.0))
}

/// The solids with a sphere around each and one around all: most rays are turned away by a
/// test that costs a dot product.
struct Prepared<'a> {
    prims: &'a [Primitive],
    spheres: Vec<(Point3<f64>, f64)>,
    all: Option<(Point3<f64>, f64)>,
}

impl<'a> Prepared<'a> {
    fn new(prims: &'a [Primitive]) -> Prepared<'a> {
        let spheres: Vec<(Point3<f64>, f64)> = prims.iter().map(|p| enclosing(&p.solid)).collect();
        let all = (!spheres.is_empty()).then(|| {
            let centre = Point3::from(
                spheres.iter().map(|(c, _)| c.coords).sum::<Vector3<f64>>() / spheres.len() as f64,
            );
            let radius = spheres
                .iter()
                .map(|(c, r)| (c - centre).norm() + r)
                .fold(0.0, f64::max);
            (centre, radius)
        });
        Prepared {
            prims,
            spheres,
            all,
        }
    }

    /// The nearest solid along the ray: distance, normal, colour.
    fn nearest(&self, o: &Point3<f64>, d: &Vector3<f64>) -> Option<(f64, Vector3<f64>, [f64; 3])> {
        let (c, r) = self.all?;
        sphere_entry(&c, r, o, d)?;
        let mut best: Option<(f64, Vector3<f64>, [f64; 3])> = None;
        for (p, (c, r)) in self.prims.iter().zip(&self.spheres) {
            let Some(entry) = sphere_entry(c, *r, o, d) else {
                continue;
            };
            if best.is_some_and(|b| entry >= b.0) {
                continue;
            }
            if let Some((t, n)) = hit(&p.solid, o, d)
                && best.is_none_or(|b| t < b.0)
            {
                best = Some((t, n, p.color));
            }
        }
        best
    }

    /// Whether any solid lies along the ray.
    fn blocks(&self, o: &Point3<f64>, d: &Vector3<f64>) -> bool {
        let Some((c, r)) = self.all else {
            return false;
        };
        if sphere_entry(&c, r, o, d).is_none() {
            return false;
        }
        self.prims
            .iter()
            .zip(&self.spheres)
            .any(|(p, (c, r))| sphere_entry(c, *r, o, d).is_some() && hit(&p.solid, o, d).is_some())
    }
}

fn mix(a: [f64; 3], b: [f64; 3], s: f64) -> [f64; 3] {
    [
        a[0] + (b[0] - a[0]) * s,
        a[1] + (b[1] - a[1]) * s,
        a[2] + (b[2] - a[2]) * s,
    ]
}

fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

fn sky(d: &Vector3<f64>) -> [f64; 3] {
    mix(SKY_HORIZON, SKY_TOP, d.z.clamp(0.0, 1.0).sqrt())
}

/// The colour seen along one ray.
fn shade(
    scene: &Prepared<'_>,
    stage: &Stage,
    light: &Vector3<f64>,
    o: &Point3<f64>,
    d: &Vector3<f64>,
    footprint: f64,
) -> [f64; 3] {
    let solid = scene.nearest(o, d);
    let ground_t = (stage.ground && d.z < -1e-9).then(|| -o.z / d.z);
    match (solid, ground_t) {
        (Some((t, n, color)), g) if g.is_none_or(|g| t < g) => {
            let n = if n.dot(d) > 0.0 { -n } else { n };
            let diffuse = n.dot(light).max(0.0);
            // Faces turned from the light still read as round: a little sky from above.
            let fill = 0.15 * (0.5 + 0.5 * n.z);
            scale(color, AMBIENT + (1.0 - AMBIENT) * diffuse + fill)
        }
        (_, Some(t)) => {
            let p = o + t * d;
            // Lines about a pixel wide wherever they are: the footprint grows with distance.
            let width = (footprint * t).max(0.006);
            let near_line = |v: f64| {
                let f = (v / stage.grid_m).rem_euclid(1.0) * stage.grid_m;
                f.min(stage.grid_m - f) < 0.5 * width
            };
            let mut c = if near_line(p.x) || near_line(p.y) {
                GRID
            } else {
                GROUND
            };
            let lit = p + 1e-6 * Vector3::z();
            if scene.blocks(&lit, light) {
                c = scale(c, 0.62);
            }
            let haze = t / (t + stage.haze_m);
            mix(c, sky(d), haze)
        }
        _ => sky(d),
    }
}

/// The solids seen by `camera` on `stage` (rows in parallel on rayon's pool).
pub fn render(prims: &[Primitive], camera: &Camera, stage: &Stage) -> Image {
    use rayon::prelude::*;
    let scene = Prepared::new(prims);
    let light = stage.light.try_normalize(1e-12).unwrap_or_else(Vector3::z);
    // The world width of one pixel at unit distance.
    let footprint = 2.0 * camera.tan_half / f64::from(camera.height);
    let mut image = Image::filled(camera.width, camera.height, [0, 0, 0]);
    const SUB: [(f64, f64); 4] = [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)];
    let row_bytes = 3 * camera.width as usize;
    image
        .rgb
        .par_chunks_mut(row_bytes)
        .enumerate()
        .for_each(|(y, row)| {
            for x in 0..camera.width as usize {
                let mut acc = [0.0; 3];
                for (sx, sy) in SUB {
                    let d = camera.ray(x as f64 + sx, y as f64 + sy);
                    let c = shade(&scene, stage, &light, &camera.eye, &d, footprint);
                    for k in 0..3 {
                        acc[k] += 0.25 * c[k];
                    }
                }
                for k in 0..3 {
                    row[3 * x + k] = (255.0 * acc[k].clamp(0.0, 1.0)).round() as u8;
                }
            }
        });
    image
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray_hits(solid: Solid, o: [f64; 3], d: [f64; 3]) -> Option<f64> {
        hit(&solid, &Point3::from(o), &Vector3::from(d).normalize()).map(|(t, _)| t)
    }

    #[test]
    fn rays_hit_each_solid_where_geometry_says() {
        let sphere = Solid::Sphere {
            centre: Point3::new(0.0, 0.0, 0.0),
            radius: 1.0,
        };
        assert!((ray_hits(sphere, [-5.0, 0.0, 0.0], [1.0, 0.0, 0.0]).unwrap() - 4.0).abs() < 1e-12);
        assert_eq!(ray_hits(sphere, [-5.0, 2.0, 0.0], [1.0, 0.0, 0.0]), None);
        assert_eq!(
            ray_hits(sphere, [-5.0, 0.0, 0.0], [-1.0, 0.0, 0.0]),
            None,
            "behind"
        );
        let capsule = Solid::Capsule {
            a: Point3::new(0.0, 0.0, -1.0),
            b: Point3::new(0.0, 0.0, 1.0),
            radius: 0.5,
        };
        // Side, cap from above, and past the end.
        assert!(
            (ray_hits(capsule, [-5.0, 0.0, 0.3], [1.0, 0.0, 0.0]).unwrap() - 4.5).abs() < 1e-12
        );
        assert!(
            (ray_hits(capsule, [0.0, 0.0, 5.0], [0.0, 0.0, -1.0]).unwrap() - 3.5).abs() < 1e-12
        );
        assert_eq!(ray_hits(capsule, [-5.0, 0.0, 1.6], [1.0, 0.0, 0.0]), None);
        let cuboid = Solid::Cuboid {
            pose: Isometry3::new(
                Vector3::new(0.0, 0.0, 0.0),
                Vector3::z() * std::f64::consts::FRAC_PI_4,
            ),
            half_extents: Vector3::new(1.0, 1.0, 1.0),
        };
        // Turned 45 degrees, its corner meets a ray along x at sqrt(2).
        let t = ray_hits(cuboid, [-5.0, 0.0, 0.0], [1.0, 0.0, 0.0]).unwrap();
        assert!((t - (5.0 - 2f64.sqrt())).abs() < 1e-9, "{t}");
        assert_eq!(ray_hits(cuboid, [-5.0, 0.0, 1.5], [1.0, 0.0, 0.0]), None);
    }

    #[test]
    fn a_camera_projects_what_it_looks_at_to_the_centre() {
        let cam = Camera::looking_at(
            Point3::new(4.0, 0.0, 1.0),
            Point3::new(0.0, 0.0, 1.0),
            40.0,
            200,
            100,
        );
        let (x, y) = cam.project(&Point3::new(0.0, 0.0, 1.0)).unwrap();
        assert!((x - 100.0).abs() < 1e-9 && (y - 50.0).abs() < 1e-9);
        // Seen from +x (facing -x), +y is to the right and up is up.
        let (x, _) = cam.project(&Point3::new(0.0, 1.0, 1.0)).unwrap();
        assert!(x > 100.0);
        assert!((cam.right() - Vector3::y()).norm() < 1e-12);
        let (_, y) = cam.project(&Point3::new(0.0, 0.0, 2.0)).unwrap();
        assert!(y < 50.0);
        assert_eq!(cam.project(&Point3::new(8.0, 0.0, 1.0)), None);
        // The ray through a projected point comes back to it.
        let p = Point3::new(0.3, -0.4, 1.2);
        let (x, y) = cam.project(&p).unwrap();
        let d = cam.ray(x, y);
        let along = (p - cam.eye).normalize();
        assert!((d - along).norm() < 1e-9);
    }

    #[test]
    fn a_lit_sphere_stands_on_a_grid_and_casts_its_shadow() {
        let prims = [Primitive {
            solid: Solid::Sphere {
                centre: Point3::new(0.0, 0.0, 0.5),
                radius: 0.5,
            },
            color: [0.9, 0.1, 0.1],
        }];
        let cam = Camera::looking_at(
            Point3::new(0.0, -4.0, 2.0),
            Point3::new(0.0, 0.0, 0.4),
            40.0,
            120,
            90,
        );
        // The light from straight above: the shadow lies under the sphere.
        let stage = Stage {
            light: Vector3::z(),
            ..Stage::default()
        };
        let image = render(&prims, &cam, &stage);
        let (cx, cy) = cam.project(&Point3::new(0.0, 0.0, 0.5)).unwrap();
        let centre = image.pixel(cx as u32, cy as u32);
        assert!(centre[0] > 150 && centre[1] < 80, "red sphere: {centre:?}");
        // The ground beside the sphere is light, the ground just in front of its base darker.
        let beside = cam.project(&Point3::new(1.3, 0.0, 0.0)).unwrap();
        let shadow = cam.project(&Point3::new(0.0, -0.3, 0.0)).unwrap();
        let lum = |p: (f64, f64)| {
            let c = image.pixel(p.0 as u32, p.1 as u32);
            c.iter().map(|v| u32::from(*v)).sum::<u32>()
        };
        assert!(
            lum(shadow) + 60 < lum(beside),
            "{} vs {}",
            lum(shadow),
            lum(beside)
        );
        // Grid lines cross the ground: along a row of ground pixels the shade changes.
        let row = (0.9 * f64::from(image.height)) as u32;
        let shades: std::collections::BTreeSet<[u8; 3]> =
            (0..image.width).map(|x| image.pixel(x, row)).collect();
        assert!(shades.len() > 2, "{shades:?}");
        // Above the horizon only sky.
        assert!(image.pixel(2, 1)[2] > image.pixel(2, 1)[0]);
    }
}

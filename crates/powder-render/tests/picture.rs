//! The picture is right: geometry where projection puts it, colours, Beer-Lambert smog,
//! dust smaller than grains, the same bytes every time.

use glam::Vec3;
use powder::solids::Motion;
use powder::{Collider, Kind, Shape};
use powder_render::{linear, Frame, Image, Options, Sphere, Stage, Volume, EXTINCTION, SAND};

fn sphere(center: Vec3, radius: f32, kind: Kind, id: u32) -> Sphere {
    Sphere {
        center,
        radius,
        kind,
        id,
    }
}

fn lin(p: [u8; 3]) -> Vec3 {
    Vec3::new(linear(p[0]), linear(p[1]), linear(p[2]))
}

fn chroma(c: Vec3) -> Vec3 {
    c / (c.x + c.y + c.z)
}

/// Pixels of `a` that differ from `b`, as (x, y).
fn changed(a: &Image, b: &Image) -> Vec<(usize, usize)> {
    let mut v = Vec::new();
    for y in 0..a.height {
        for x in 0..a.width {
            if a.pixel(x, y) != b.pixel(x, y) {
                v.push((x, y));
            }
        }
    }
    v
}

fn no_floor(w: usize, h: usize) -> Options {
    Options {
        width: w,
        height: h,
        floor: false,
        ..Options::default()
    }
}

#[test]
fn a_ball_of_grains_covers_the_disc_that_projection_predicts_in_sand_colour() {
    let (n, dx) = ([64, 64, 64], 0.01);
    let c = Vec3::splat(0.32);
    let (dist, fov, w, h) = (0.6f32, 40.0f32, 480, 360);
    let stage = Stage::new(
        n,
        dx,
        &[],
        Some((c + Vec3::Z * dist, c, fov)),
        no_floor(w, h),
    );
    // Grains of radius r inside a ball of radius 0.1 m, on a lattice of spacing 1.4 r,
    // dense enough that no line of sight passes between them.
    let r = 0.0025f32;
    let mut spheres = Vec::new();
    let m = (0.1 / (1.4 * r)) as i32;
    for i in -m..=m {
        for j in -m..=m {
            for k in -m..=m {
                let p = c + Vec3::new(i as f32, j as f32, k as f32) * 1.4 * r;
                if (p - c).length() <= 0.1 - r {
                    spheres.push(sphere(p, r, Kind::Grain, spheres.len() as u32));
                }
            }
        }
    }
    assert!(spheres.len() > 30_000);
    let ball = spheres
        .iter()
        .map(|s| (s.center - c).length() + r)
        .fold(0.0f32, f32::max);
    let focal = h as f32 / (2.0 * (fov.to_radians() / 2.0).tan());
    // The silhouette of a ball of radius R at distance D: tan of its half angle is R / sqrt(D^2 - R^2).
    let predicted = focal * ball / (dist * dist - ball * ball).sqrt();

    let empty = stage.render(&Frame::default());
    let img = stage.render(&Frame {
        spheres,
        smog: None,
        ..Frame::default()
    });
    let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
    let radius =
        |x: usize, y: usize| ((x as f32 + 0.5 - cx).powi(2) + (y as f32 + 0.5 - cy).powi(2)).sqrt();
    let covered = changed(&img, &empty);
    let equivalent = (covered.len() as f32 / std::f32::consts::PI).sqrt();
    assert!(
        (equivalent - predicted).abs() <= 2.0,
        "covered disc radius {equivalent:.2} px, projection predicts {predicted:.2} px"
    );
    // Background everywhere outside the disc; every pixel inside it drawn.
    let outermost = covered
        .iter()
        .map(|&(x, y)| radius(x, y))
        .fold(0.0, f32::max);
    assert!(
        outermost <= predicted + 2.0,
        "a covered pixel at {outermost:.1} px"
    );
    for y in 0..h {
        for x in 0..w {
            if radius(x, y) < predicted - 2.0 {
                assert_ne!(img.pixel(x, y), empty.pixel(x, y), "({x}, {y}) not drawn");
            }
        }
    }
    // Sand coloured: the mean colour of the inner disc has sand's chromaticity.
    let mut sum = Vec3::ZERO;
    let mut count = 0;
    for &(x, y) in &covered {
        if radius(x, y) < predicted * 0.6 {
            sum += lin(img.pixel(x, y));
            count += 1;
        }
    }
    let mean = sum / count as f32;
    let (got, want) = (chroma(mean), chroma(lin(SAND)));
    assert!(
        (got - want).abs().max_element() < 0.04,
        "mean colour {mean} has chromaticity {got}, sand's is {want}"
    );
    assert!(mean.x > mean.y && mean.y > mean.z && mean.x > 0.1, "{mean}");
}

#[test]
fn a_slab_of_smog_darkens_a_white_background_by_beer_lambert() {
    let (n, dx) = ([16, 16, 16], 0.01f32);
    let mid = 0.08;
    let opts = Options {
        width: 200,
        height: 150,
        background: Some([1.0, 1.0, 1.0]),
        floor: false,
        smog_albedo: 0.0,
        ..Options::default()
    };
    let stage = Stage::new(
        n,
        dx,
        &[],
        Some((Vec3::new(-0.5, mid, mid), Vec3::new(0.0, mid, mid), 20.0)),
        opts.clone(),
    );
    // Uniform density in cells 4..12 along x (x from 0.04 to 0.12 m), all of y and z.
    let rho = 0.15f32;
    let mut smog = Volume::<f32>::new(n, dx);
    for k in 0..16 {
        for j in 0..16 {
            for i in 4..12 {
                let at = smog.index(i, j, k);
                smog.data[at] = rho;
            }
        }
    }
    let img = stage.render(&Frame {
        spheres: Vec::new(),
        smog: Some(smog),
        ..Frame::default()
    });
    let v = stage.view();
    let mut checked = 0;
    for y in 60..90 {
        for x in 85..115 {
            let u = v.ray(x as f32 + 0.5, y as f32 + 0.5).normalize();
            let length = 0.08 / u.x;
            let want = (-EXTINCTION * rho * length).exp();
            let got = lin(img.pixel(x, y));
            for ch in got.to_array() {
                assert!(
                    (ch / want - 1.0).abs() < 0.05,
                    "({x}, {y}): transmittance {ch:.4}, Beer-Lambert gives {want:.4}"
                );
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 900);
    assert!((0.3..0.6).contains(&(-EXTINCTION * rho * 0.08).exp()));
    // A ray that passes above the domain keeps the white.
    assert_eq!(img.pixel(0, 0), [255, 255, 255]);
}

#[test]
fn dust_renders_smaller_and_lighter_than_a_grain_at_the_same_place() {
    let (n, dx) = ([64, 64, 64], 0.01);
    let c = Vec3::splat(0.32);
    let stage = Stage::new(
        n,
        dx,
        &[],
        Some((c + Vec3::new(0.02, 0.03, 0.1), c, 40.0)),
        no_floor(480, 360),
    );
    let empty = stage.render(&Frame::default());
    let draw = |kind, radius| {
        let img = stage.render(&Frame {
            spheres: vec![sphere(c, radius, kind, 7)],
            smog: None,
            ..Frame::default()
        });
        let px = changed(&img, &empty);
        let mean = px.iter().map(|&(x, y)| lin(img.pixel(x, y))).sum::<Vec3>() / px.len() as f32;
        (px.len(), mean)
    };
    // Radii as the PLY writes them: a dust particle of a quarter grain's mass.
    let r = 0.0025f32;
    let (grain, grain_colour) = draw(Kind::Grain, r);
    let (dust, dust_colour) = draw(Kind::Dust, r * 0.25f32.cbrt());
    assert!(grain > 300, "{grain} pixels");
    assert!(dust < grain, "dust {dust} px, grain {grain} px");
    let ratio = (dust as f32 / grain as f32).sqrt();
    assert!(
        (ratio - 0.25f32.cbrt()).abs() < 0.05,
        "dust/grain radius on screen {ratio:.3}, in the PLY {:.3}",
        0.25f32.cbrt()
    );
    let luma = |c: Vec3| c.dot(Vec3::new(0.2126, 0.7152, 0.0722));
    assert!(luma(dust_colour) > luma(grain_colour) * 1.1);
}

/// A heap, a thrown blob of dust, a collider and a cloud of smog.
fn busy_frame(n: [usize; 3], dx: f32) -> Frame {
    let mut spheres = Vec::new();
    let r = dx / 4.0;
    for i in 0..60 {
        for j in 0..20 {
            for k in 0..60 {
                let p = Vec3::new(
                    0.1 + i as f32 * 2.0 * r,
                    0.0 + (j as f32 + 0.5) * 2.0 * r,
                    0.1 + k as f32 * 2.0 * r,
                );
                let heap = 0.12 - 0.5 * (Vec3::new(p.x - 0.25, 0.0, p.z - 0.25)).length();
                if p.y < heap {
                    spheres.push(sphere(p, r, Kind::Grain, spheres.len() as u32));
                }
            }
        }
    }
    for i in 0..500 {
        let a = i as f32 * 0.618;
        let p = Vec3::new(
            0.45 + 0.03 * a.sin(),
            0.2 + 0.0003 * i as f32,
            0.3 + 0.03 * a.cos(),
        );
        spheres.push(sphere(p, r * 0.6, Kind::Dust, 100_000 + i));
    }
    let mut smog = Volume::<f32>::new(n, dx);
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let p = (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * dx;
                let d = (p - Vec3::new(0.42, 0.22, 0.3)).length();
                let at = smog.index(i, j, k);
                smog.data[at] = 0.05 * (-(d * d) / 0.004).exp();
            }
        }
    }
    Frame {
        spheres,
        smog: Some(smog),
        ..Frame::default()
    }
}

#[test]
fn the_same_frame_gives_the_same_bytes_at_any_thread_count() {
    let (n, dx) = ([48, 32, 48], 0.01);
    let collider = Shape::Box {
        min: Vec3::new(0.3, 0.0, 0.05),
        max: Vec3::new(0.4, 0.06, 0.15),
    };
    let opts = Options {
        width: 320,
        height: 180,
        ..Options::default()
    };
    let stage = Stage::new(n, dx, &[Collider::fixed(collider, 0.5)], None, opts);
    let frame = busy_frame(n, dx);
    assert!(frame.spheres.len() > 5_000);
    let a = stage.render(&frame).encode_png().unwrap();
    let b = stage.render(&frame).encode_png().unwrap();
    assert!(a == b, "two renders differ");
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let c = one.install(|| stage.render(&frame)).encode_png().unwrap();
    let three = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap();
    let d = three.install(|| stage.render(&frame)).encode_png().unwrap();
    assert!(a == c && a == d, "thread count changes the picture");
}

#[test]
fn shadows_fall_on_the_floor_and_smog_casts_them_too() {
    let (n, dx) = ([32, 32, 32], 0.01);
    let c = Vec3::new(0.16, 0.0, 0.16);
    // Looking straight down at the floor, so floor pixels map back to floor points.
    let opts = Options {
        width: 200,
        height: 200,
        ..Options::default()
    };
    let stage = Stage::new(n, dx, &[], Some((c + Vec3::Y * 0.8, c, 30.0)), opts);
    let empty = stage.render(&Frame::default());
    // A sphere of grains up in the air at the centre: its shadow falls away from the sun,
    // which is at -x and +z; the image's right is +x and its top is -z.
    let mut spheres = Vec::new();
    let ball = Vec3::new(0.16, 0.15, 0.16);
    let r = 0.0025;
    for i in -8..=8 {
        for j in -8..=8 {
            for k in -8..=8 {
                let p = ball + Vec3::new(i as f32, j as f32, k as f32) * 2.0 * r;
                if (p - ball).length() < 0.04 {
                    spheres.push(sphere(p, r, Kind::Grain, spheres.len() as u32));
                }
            }
        }
    }
    let img = stage.render(&Frame {
        spheres,
        smog: None,
        ..Frame::default()
    });
    let v = stage.view();
    // Where the shadow's centre falls: along the sun ray from the ball to y = 0.
    let sun = Vec3::new(-0.42, 0.84, 0.34).normalize();
    let at = ball - sun * (ball.y / sun.y);
    let (sx, sy, _) = v.project(at).unwrap();
    let luma = |p: [u8; 3]| lin(p).dot(Vec3::new(0.2126, 0.7152, 0.0722));
    let (x, y) = (sx as usize, sy as usize);
    assert!(
        luma(img.pixel(x, y)) < 0.6 * luma(empty.pixel(x, y)),
        "no shadow at ({x}, {y})"
    );
    // The same place opposite the ball is lit as without it.
    let mirror = ball + sun * (ball.y / sun.y) - Vec3::Y * 2.0 * ball.y;
    let (mx, my, _) = v.project(Vec3::new(mirror.x, 0.0, mirror.z)).unwrap();
    assert!(
        (luma(img.pixel(mx as usize, my as usize)) - luma(empty.pixel(mx as usize, my as usize)))
            .abs()
            < 0.02
    );

    // A cloud of smog in the same place darkens the floor where the ball's shadow fell.
    let mut smog = Volume::<f32>::new(n, dx);
    for k in 0..32 {
        for j in 0..32 {
            for i in 0..32 {
                let p = (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * 0.01;
                if (p - ball).length() < 0.04 {
                    let idx = smog.index(i, j, k);
                    smog.data[idx] = 0.5;
                }
            }
        }
    }
    let cloud = stage.render(&Frame {
        spheres: Vec::new(),
        smog: Some(smog),
        ..Frame::default()
    });
    assert!(
        luma(cloud.pixel(x, y)) < 0.8 * luma(empty.pixel(x, y)),
        "smog casts no shadow at ({x}, {y})"
    );
}

#[test]
fn colliders_and_the_floor_are_drawn() {
    let (n, dx) = ([32, 16, 32], 0.01);
    let stage_with = |colliders: &[Collider]| {
        Stage::new(
            n,
            dx,
            colliders,
            None,
            Options {
                width: 160,
                height: 90,
                ..Options::default()
            },
        )
    };
    let ball = Shape::Sphere {
        center: Vec3::new(0.16, 0.05, 0.16),
        radius: 0.05,
    };
    let with = stage_with(&[Collider::fixed(ball, 0.5)]).render(&Frame::default());
    let without = stage_with(&[]).render(&Frame::default());
    let v = stage_with(&[]).view().to_owned();
    let (x, y, _) = v.project(Vec3::new(0.16, 0.05, 0.16)).unwrap();
    assert_ne!(
        with.pixel(x as usize, y as usize),
        without.pixel(x as usize, y as usize)
    );
    // The floor differs from the sky: the bottom centre is floor, the top the sky.
    let floor = without.pixel(80, 85);
    let sky = without.pixel(80, 1);
    assert_ne!(floor, sky);
    let no_floor = Stage::new(n, dx, &[], None, no_floor(160, 90)).render(&Frame::default());
    assert_ne!(no_floor.pixel(80, 85), floor);
}

#[test]
fn the_camera_comes_from_the_scene() {
    let scene = powder_scene::Scene::from_str(
        "[domain]\nresolution = [16, 16, 16]\n[camera]\nposition = [1.0, 0.5, 2.0]\ntarget = [0.08, 0.02, 0.08]\nfov = 30\n",
        "cam.toml",
    )
    .unwrap();
    let stage = Stage::from_scene(&scene, no_floor(64, 48));
    let v = stage.view();
    assert_eq!(v.position, Vec3::new(1.0, 0.5, 2.0));
    let (x, y, _) = v.project(Vec3::new(0.08, 0.02, 0.08)).unwrap();
    assert!((x - 32.0).abs() < 1e-3 && (y - 24.0).abs() < 1e-3);
    assert!((v.focal - 48.0 / (2.0 * 15f32.to_radians().tan())).abs() < 1e-3);
}

#[test]
fn moving_colliders_are_drawn_where_they_are_at_the_frame_time() {
    let (n, dx) = ([32, 16, 32], 0.01);
    let ball = Collider {
        shape: Shape::Sphere {
            center: Vec3::new(0.1, 0.05, 0.16),
            radius: 0.04,
        },
        friction: 0.5,
        motion: Motion::Oscillating {
            axis: Vec3::X,
            amplitude: 0.12,
            period: 1.0,
            start: 0.0,
        },
    };
    let stage = Stage::new(n, dx, &[ball], None, no_floor(160, 90));
    let at = |t: f32| {
        stage.render(&Frame {
            time: t,
            ..Frame::default()
        })
    };
    let (rest, swung) = (at(0.0), at(0.25));
    let empty = Stage::new(n, dx, &[], None, no_floor(160, 90)).render(&Frame::default());
    let v = stage.view();
    let pixel = |p: Vec3| {
        let (x, y, _) = v.project(p).unwrap();
        (x as usize, y as usize)
    };
    // A quarter period on, the ball has moved 0.12 m along x.
    let (a, b) = (
        pixel(Vec3::new(0.1, 0.05, 0.16)),
        pixel(Vec3::new(0.22, 0.05, 0.16)),
    );
    assert_ne!(rest.pixel(a.0, a.1), empty.pixel(a.0, a.1));
    assert_eq!(rest.pixel(b.0, b.1), empty.pixel(b.0, b.1));
    assert_ne!(swung.pixel(b.0, b.1), empty.pixel(b.0, b.1));
    assert_eq!(swung.pixel(a.0, a.1), empty.pixel(a.0, a.1));
}

//! Deterministic procedural noise for the textures: integer hashing, 3D value noise and fractal sums.
//!
//! Hash-based (no tables, no global state), so a texture depends only on the point and the material seed, and
//! images are identical whatever the thread count.

use glam::Vec3;

/// A 32-bit integer hash (the "lowbias32" mixer of Chris Wellons' hash-prospector), good enough for textures.
pub fn hash_u32(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x
}

/// Hash of a lattice point and a seed, mapped to `[0, 1)`.
pub fn hash3(ix: i32, iy: i32, iz: i32, seed: u32) -> f32 {
    let h = hash_u32(
        (ix as u32).wrapping_mul(0x8da6_b343)
            ^ (iy as u32).wrapping_mul(0xd816_3841)
            ^ (iz as u32).wrapping_mul(0xcb1a_b31f)
            ^ hash_u32(seed),
    );
    (h >> 8) as f32 / (1u32 << 24) as f32
}

/// Value noise in `[0, 1)`: trilinear interpolation of lattice hashes with a smoothstep fade.
pub fn value_noise(p: Vec3, seed: u32) -> f32 {
    let f = p.floor();
    let (ix, iy, iz) = (f.x as i32, f.y as i32, f.z as i32);
    let t = p - f;
    let s = t * t * (Vec3::splat(3.0) - 2.0 * t);
    let lerp = |a: f32, b: f32, w: f32| a + (b - a) * w;
    let mut c = [0.0f32; 8];
    for (k, ck) in c.iter_mut().enumerate() {
        let (dx, dy, dz) = ((k & 1) as i32, ((k >> 1) & 1) as i32, ((k >> 2) & 1) as i32);
        *ck = hash3(ix + dx, iy + dy, iz + dz, seed);
    }
    let x00 = lerp(c[0], c[1], s.x);
    let x10 = lerp(c[2], c[3], s.x);
    let x01 = lerp(c[4], c[5], s.x);
    let x11 = lerp(c[6], c[7], s.x);
    lerp(lerp(x00, x10, s.y), lerp(x01, x11, s.y), s.z)
}

/// Fractal sum of `octaves` value-noise layers (each twice the frequency, half the weight), in `[0, 1)`.
pub fn fbm(p: Vec3, octaves: u32, seed: u32) -> f32 {
    let (mut sum, mut weight, mut total, mut q) = (0.0, 1.0, 0.0, p);
    for o in 0..octaves {
        sum += weight * value_noise(q, seed.wrapping_add(o * 7919));
        total += weight;
        weight *= 0.5;
        q *= 2.0;
    }
    sum / total
}

#[cfg(test)]
mod tests {
    use super::*;

    /// At lattice points the noise equals the lattice hash (fade weights 0), and it stays in [0, 1).
    #[test]
    fn value_noise_interpolates_lattice() {
        let v = value_noise(Vec3::new(3.0, -2.0, 5.0), 9);
        assert_eq!(v, hash3(3, -2, 5, 9));
        for i in 0..1000 {
            let p = Vec3::new(i as f32 * 0.173, i as f32 * -0.31, i as f32 * 0.071);
            let n = fbm(p, 4, 1);
            assert!((0.0..1.0).contains(&n));
        }
    }
}

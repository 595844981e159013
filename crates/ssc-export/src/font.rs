//! A built-in 5×7 bitmap font for the legends and titles of `render.png` (upper case, digits, a few
//! symbols), so that rendering needs no font file and no system library. Lower case is drawn as upper case;
//! unknown characters as `?`.

use image::{Rgb, RgbImage};

/// Glyph cell width in font pixels.
pub const GLYPH_W: u32 = 5;
/// Glyph cell height in font pixels.
pub const GLYPH_H: u32 = 7;
/// Horizontal advance per character (glyph plus one column of spacing), font pixels.
pub const ADVANCE: u32 = GLYPH_W + 1;

/// The glyphs, 7 rows of 5 columns each (`#` = ink), rows separated by `|`.
const GLYPHS: &[(char, &str)] = &[
    ('A', ".###.|#...#|#...#|#####|#...#|#...#|#...#"),
    ('B', "####.|#...#|#...#|####.|#...#|#...#|####."),
    ('C', ".###.|#...#|#....|#....|#....|#...#|.###."),
    ('D', "####.|#...#|#...#|#...#|#...#|#...#|####."),
    ('E', "#####|#....|#....|####.|#....|#....|#####"),
    ('F', "#####|#....|#....|####.|#....|#....|#...."),
    ('G', ".###.|#...#|#....|#.###|#...#|#...#|.####"),
    ('H', "#...#|#...#|#...#|#####|#...#|#...#|#...#"),
    ('I', ".###.|..#..|..#..|..#..|..#..|..#..|.###."),
    ('J', "..###|...#.|...#.|...#.|...#.|#..#.|.##.."),
    ('K', "#...#|#..#.|#.#..|##...|#.#..|#..#.|#...#"),
    ('L', "#....|#....|#....|#....|#....|#....|#####"),
    ('M', "#...#|##.##|#.#.#|#.#.#|#...#|#...#|#...#"),
    ('N', "#...#|#...#|##..#|#.#.#|#..##|#...#|#...#"),
    ('O', ".###.|#...#|#...#|#...#|#...#|#...#|.###."),
    ('P', "####.|#...#|#...#|####.|#....|#....|#...."),
    ('Q', ".###.|#...#|#...#|#...#|#.#.#|#..#.|.##.#"),
    ('R', "####.|#...#|#...#|####.|#.#..|#..#.|#...#"),
    ('S', ".####|#....|#....|.###.|....#|....#|####."),
    ('T', "#####|..#..|..#..|..#..|..#..|..#..|..#.."),
    ('U', "#...#|#...#|#...#|#...#|#...#|#...#|.###."),
    ('V', "#...#|#...#|#...#|#...#|#...#|.#.#.|..#.."),
    ('W', "#...#|#...#|#...#|#.#.#|#.#.#|#.#.#|.#.#."),
    ('X', "#...#|#...#|.#.#.|..#..|.#.#.|#...#|#...#"),
    ('Y', "#...#|#...#|.#.#.|..#..|..#..|..#..|..#.."),
    ('Z', "#####|....#|...#.|..#..|.#...|#....|#####"),
    ('0', ".###.|#...#|#..##|#.#.#|##..#|#...#|.###."),
    ('1', "..#..|.##..|..#..|..#..|..#..|..#..|.###."),
    ('2', ".###.|#...#|....#|...#.|..#..|.#...|#####"),
    ('3', "#####|...#.|..#..|...#.|....#|#...#|.###."),
    ('4', "...#.|..##.|.#.#.|#..#.|#####|...#.|...#."),
    ('5', "#####|#....|####.|....#|....#|#...#|.###."),
    ('6', "..##.|.#...|#....|####.|#...#|#...#|.###."),
    ('7', "#####|....#|...#.|..#..|.#...|.#...|.#..."),
    ('8', ".###.|#...#|#...#|.###.|#...#|#...#|.###."),
    ('9', ".###.|#...#|#...#|.####|....#|...#.|.##.."),
    (' ', ".....|.....|.....|.....|.....|.....|....."),
    ('-', ".....|.....|.....|#####|.....|.....|....."),
    ('_', ".....|.....|.....|.....|.....|.....|#####"),
    ('.', ".....|.....|.....|.....|.....|.##..|.##.."),
    (':', ".....|.##..|.##..|.....|.##..|.##..|....."),
    ('/', "....#|....#|...#.|..#..|.#...|#....|#...."),
    ('(', "...#.|..#..|.#...|.#...|.#...|..#..|...#."),
    (')', ".#...|..#..|...#.|...#.|...#.|..#..|.#..."),
    ('|', "..#..|..#..|..#..|..#..|..#..|..#..|..#.."),
    ('=', ".....|.....|#####|.....|#####|.....|....."),
    ('+', ".....|..#..|..#..|#####|..#..|..#..|....."),
    ('%', "##...|##..#|...#.|..#..|.#...|#..##|...##"),
    ('?', ".###.|#...#|....#|...#.|..#..|.....|..#.."),
];

/// The rows of `c`'s glyph as 5-bit masks (bit 4 = leftmost column).
fn glyph_rows(c: char) -> [u8; 7] {
    let c = c.to_ascii_uppercase();
    let pattern = GLYPHS
        .iter()
        .find(|(g, _)| *g == c)
        .or_else(|| GLYPHS.iter().find(|(g, _)| *g == '?'))
        .map_or("", |(_, p)| p);
    let mut rows = [0u8; 7];
    for (row, bits) in rows.iter_mut().zip(pattern.split('|')) {
        *row = bits
            .bytes()
            .fold(0, |acc, b| (acc << 1) | u8::from(b == b'#'));
    }
    rows
}

/// Width in image pixels of `text` at `scale` (no trailing spacing).
pub fn text_width(text: &str, scale: u32) -> u32 {
    let n = text.chars().count() as u32;
    if n == 0 { 0 } else { (n * ADVANCE - 1) * scale }
}

/// Draws `text` with its top-left corner at `(x, y)`, each font pixel a `scale`×`scale` square; clipped at
/// the image border.
pub fn draw_text(img: &mut RgbImage, x: u32, y: u32, text: &str, scale: u32, rgb: [u8; 3]) {
    for (i, c) in text.chars().enumerate() {
        let x0 = x + i as u32 * ADVANCE * scale;
        for (r, bits) in glyph_rows(c).iter().enumerate() {
            for col in 0..GLYPH_W {
                if bits & (1 << (GLYPH_W - 1 - col)) == 0 {
                    continue;
                }
                for dy in 0..scale {
                    for dx in 0..scale {
                        let (px, py) = (x0 + col * scale + dx, y + r as u32 * scale + dy);
                        if px < img.width() && py < img.height() {
                            img.put_pixel(px, py, Rgb(rgb));
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_glyph_is_7_rows_of_5() {
        for (c, p) in GLYPHS {
            let rows: Vec<&str> = p.split('|').collect();
            assert_eq!(rows.len(), 7, "{c}");
            assert!(
                rows.iter()
                    .all(|r| r.len() == 5 && r.bytes().all(|b| b == b'#' || b == b'.')),
                "{c}"
            );
        }
    }

    /// "L" is a vertical bar in column 0 plus a full bottom row: 7 + 4 = 11 ink pixels at scale 1.
    #[test]
    fn draws_an_l() {
        let mut img = RgbImage::new(10, 10);
        draw_text(&mut img, 1, 1, "l", 1, [255, 255, 255]);
        let ink = img.pixels().filter(|p| p.0 == [255, 255, 255]).count();
        assert_eq!(ink, 11);
        assert_eq!(img.get_pixel(1, 1).0, [255; 3]);
        assert_eq!(img.get_pixel(5, 7).0, [255; 3]);
        assert_eq!(img.get_pixel(2, 1).0, [0; 3]);
        assert_eq!(text_width("ab", 2), 22);
        // Unknown characters fall back to '?'.
        assert_eq!(glyph_rows('~'), glyph_rows('?'));
    }
}

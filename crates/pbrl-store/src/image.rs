//! The store's camera frames as pixels: a frame is the encoded image as recorded (JPEG or
//! PNG, the manifest's `frames.encoding`); readers that need its pixels (the labelling
//! page's clips, the LeRobot export's image statistics) decode it here.

/// An encoded image (JPEG or PNG) as RGB rows.
pub fn decode_rgb(bytes: &[u8]) -> Result<(u32, u32, Vec<u8>), String> {
    match crate::frame_encoding(bytes) {
        Some("png") => {
            let mut dec = png::Decoder::new(std::io::Cursor::new(bytes));
            dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
            let mut r = dec.read_info().map_err(|e| format!("PNG: {e}"))?;
            let mut buf = vec![0; r.output_buffer_size()];
            let info = r.next_frame(&mut buf).map_err(|e| format!("PNG: {e}"))?;
            let px = (info.width * info.height) as usize;
            let buf = &buf[..info.buffer_size()];
            let rgb = match info.color_type {
                png::ColorType::Rgb => buf.to_vec(),
                png::ColorType::Rgba => buf.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
                png::ColorType::Grayscale => buf.iter().flat_map(|&g| [g, g, g]).collect(),
                png::ColorType::GrayscaleAlpha => buf.chunks_exact(2).flat_map(|p| [p[0], p[0], p[0]]).collect(),
                png::ColorType::Indexed => return Err("PNG: an indexed image left unexpanded".into()),
            };
            debug_assert_eq!(rgb.len(), px * 3);
            Ok((info.width, info.height, rgb))
        }
        Some("jpeg") => {
            let mut dec = jpeg_decoder::Decoder::new(bytes);
            let pixels = dec.decode().map_err(|e| format!("JPEG: {e}"))?;
            let info = dec.info().ok_or("JPEG: no header")?;
            let (w, h) = (u32::from(info.width), u32::from(info.height));
            let rgb = match info.pixel_format {
                jpeg_decoder::PixelFormat::RGB24 => pixels,
                jpeg_decoder::PixelFormat::L8 => pixels.iter().flat_map(|&g| [g, g, g]).collect(),
                jpeg_decoder::PixelFormat::L16 => pixels.chunks_exact(2).flat_map(|p| [p[0], p[0], p[0]]).collect(),
                jpeg_decoder::PixelFormat::CMYK32 => pixels
                    .chunks_exact(4)
                    .flat_map(|p| {
                        let k = 255 - u16::from(p[3]);
                        [p[0], p[1], p[2]].map(|c| ((255 - u16::from(c)) * k / 255) as u8)
                    })
                    .collect(),
            };
            Ok((w, h, rgb))
        }
        _ => Err("a frame that is neither JPEG nor PNG".into()),
    }
}


/// The width and height of an encoded image, from its header alone.
pub fn size(bytes: &[u8]) -> Result<(u32, u32), String> {
    match crate::frame_encoding(bytes) {
        Some("png") => {
            let r = png::Decoder::new(std::io::Cursor::new(bytes)).read_info().map_err(|e| format!("PNG: {e}"))?;
            let info = r.info();
            Ok((info.width, info.height))
        }
        Some("jpeg") => {
            let mut dec = jpeg_decoder::Decoder::new(bytes);
            dec.read_info().map_err(|e| format!("JPEG: {e}"))?;
            let info = dec.info().ok_or("JPEG: no header")?;
            Ok((u32::from(info.width), u32::from(info.height)))
        }
        _ => Err("a frame that is neither JPEG nor PNG".into()),
    }
}

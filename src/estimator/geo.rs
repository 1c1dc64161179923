//! The local navigation frame: NED with its origin at a WGS-84 point.
//!
//! The conversion goes through ECEF on the WGS-84 ellipsoid (the `map_3d` crate), so that a
//! position is exact wherever the vehicle goes, not only near the origin.

/// A WGS-84 position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoPoint {
    /// Latitude, degrees, north positive.
    pub lat_deg: f64,
    /// Longitude, degrees, east positive.
    pub lon_deg: f64,
    /// Height above the ellipsoid, m.
    pub alt_m: f64,
}

impl GeoPoint {
    pub fn new(lat_deg: f64, lon_deg: f64, alt_m: f64) -> Self {
        GeoPoint {
            lat_deg,
            lon_deg,
            alt_m,
        }
    }

    /// True when the coordinates are finite and on the globe.
    pub fn is_valid(&self) -> bool {
        self.lat_deg.is_finite()
            && self.lon_deg.is_finite()
            && self.alt_m.is_finite()
            && self.lat_deg.abs() <= 90.0
            && self.lon_deg.abs() <= 180.0
    }
}

/// A local NED frame anchored at `origin`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalFrame {
    pub origin: GeoPoint,
}

impl LocalFrame {
    pub fn new(origin: GeoPoint) -> Self {
        LocalFrame { origin }
    }

    /// North, east, down of `p` from the origin, m.
    pub fn to_ned(&self, p: &GeoPoint) -> [f64; 3] {
        let (n, e, d) = map_3d::geodetic2ned(
            p.lat_deg.to_radians(),
            p.lon_deg.to_radians(),
            p.alt_m,
            self.origin.lat_deg.to_radians(),
            self.origin.lon_deg.to_radians(),
            self.origin.alt_m,
            map_3d::Ellipsoid::WGS84,
        );
        [n, e, d]
    }

    /// The WGS-84 point at north, east, down (m) from the origin.
    pub fn to_geo(&self, ned_m: [f64; 3]) -> GeoPoint {
        let (lat, lon, alt) = map_3d::ned2geodetic(
            ned_m[0],
            ned_m[1],
            ned_m[2],
            self.origin.lat_deg.to_radians(),
            self.origin.lon_deg.to_radians(),
            self.origin.alt_m,
            map_3d::Ellipsoid::WGS84,
        );
        GeoPoint::new(lat.to_degrees(), lon.to_degrees(), alt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_millimetre_exact_over_ten_km() {
        let f = LocalFrame::new(GeoPoint::new(36.6, -121.9, 0.0));
        for ned in [
            [0.0, 0.0, 0.0],
            [10_000.0, -3_000.0, 5.0],
            [-250.0, 7_500.0, 0.0],
        ] {
            let g = f.to_geo(ned);
            let back = f.to_ned(&g);
            for k in 0..3 {
                assert!((back[k] - ned[k]).abs() < 1e-3, "{ned:?} -> {back:?}");
            }
        }
        // One minute of latitude is about 1852 m.
        let n = f.to_ned(&GeoPoint::new(36.6 + 1.0 / 60.0, -121.9, 0.0))[0];
        assert!((n - 1850.0).abs() < 5.0, "{n}");
    }
}

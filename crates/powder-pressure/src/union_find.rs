//! Disjoint sets of indices by a parent array (`parent[x] == x` at a root), whose roots are
//! their smallest members: sets found by joining neighbours come out the same whatever the
//! order of the joins (the sealed regions here, the grains' rigid groups).

/// The root of `a`'s set: its smallest member.
pub fn find(parent: &mut [u32], mut a: u32) -> u32 {
    while parent[a as usize] != a {
        // Path halving, which keeps `parent[x] <= x`.
        let g = parent[parent[a as usize] as usize];
        parent[a as usize] = g;
        a = g;
    }
    a
}

/// Joins the sets of `a` and `b` under the smaller root.
pub fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    parent[ra.max(rb) as usize] = ra.min(rb);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Joined in any order, the sets and their roots are the same: each set's smallest.
    #[test]
    fn roots_are_the_smallest_members_in_any_order() {
        let joins = [(5, 9), (9, 2), (7, 8), (3, 7), (0, 0), (8, 11), (2, 6)];
        for order in [false, true] {
            let mut parent: Vec<u32> = (0..12).collect();
            let mut list = joins.to_vec();
            if order {
                list.reverse();
            }
            for (a, b) in list {
                union(&mut parent, b, a);
            }
            let roots: Vec<u32> = (0..12).map(|x| find(&mut parent, x)).collect();
            assert_eq!(roots, [0, 1, 2, 3, 4, 2, 2, 3, 3, 2, 10, 3]);
        }
    }
}

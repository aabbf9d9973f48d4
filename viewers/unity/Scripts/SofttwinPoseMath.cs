// Engine-free pose logic of the Unity client: validation of a parsed message, the frame of the
// imported rig, and the map from wire bone names to the renderer's bones. Plain C# (compiles and
// runs under mcs/mono in tests/headset/test_headset_csharp.py); the MonoBehaviours wrap it.
using System;
using System.Collections.Generic;

namespace Softtwin.Headset
{
    /// A local bone pose as plain floats (position in metres, unit quaternion x, y, z, w).
    public struct BonePose
    {
        public float px, py, pz, qx, qy, qz, qw;

        public BonePose(float px, float py, float pz, float qx, float qy, float qz, float qw)
        {
            this.px = px; this.py = py; this.pz = pz;
            this.qx = qx; this.qy = qy; this.qz = qz; this.qw = qw;
        }
    }

    /// How the rig in the scene was brought into Unity. The wire format is in the protocol's Unity
    /// frame (softtwin (x, y, z) -> (-y, z, x)); an importer of the rig's .glb uses its own map from
    /// glTF (= softtwin axes, metres) to Unity. Both maps are reflections, so the two Unity frames
    /// differ by a proper rotation R, and a local pose converts by conjugation: p' = R p,
    /// q'.xyz = R q.xyz, q'.w = q.w (valid bone by bone, since R is the same for every bone).
    public enum RigFrame
    {
        /// glTFast (Unity's glTF importer): glTF (x, y, z) -> (-x, y, z).
        GltfFast,
        /// UniVRM, UnityGLTF: glTF (x, y, z) -> (x, y, -z).
        GltfFlipZ,
        /// A rig authored in the protocol's own Unity frame: poses are used as they arrive.
        Protocol,
    }

    public static class PoseMath
    {
        // Rows of R for each RigFrame: v = R u, u in the protocol frame.
        static readonly int[][,] Rotations =
        {
            new int[,] { { 0, 0, -1 }, { -1, 0, 0 }, { 0, 1, 0 } },   // GltfFast: (-uz, -ux, uy)
            new int[,] { { 0, 0, 1 }, { -1, 0, 0 }, { 0, -1, 0 } },   // GltfFlipZ: (uz, -ux, -uy)
            new int[,] { { 1, 0, 0 }, { 0, 1, 0 }, { 0, 0, 1 } },     // Protocol
        };

        static void Rotate(int[,] r, float x, float y, float z, out float ox, out float oy, out float oz)
        {
            ox = r[0, 0] * x + r[0, 1] * y + r[0, 2] * z;
            oy = r[1, 0] * x + r[1, 1] * y + r[1, 2] * z;
            oz = r[2, 0] * x + r[2, 1] * y + r[2, 2] * z;
        }

        /// A wire pose in the frame of the rig in the scene (the quaternion renormalised).
        public static BonePose ToRigFrame(PoseMsg pose, RigFrame frame)
        {
            int[,] r = Rotations[(int)frame];
            BonePose o = new BonePose();
            Rotate(r, pose.position.x, pose.position.y, pose.position.z, out o.px, out o.py, out o.pz);
            Rotate(r, pose.orientation.x, pose.orientation.y, pose.orientation.z, out o.qx, out o.qy, out o.qz);
            o.qw = pose.orientation.w;
            double n = Math.Sqrt((double)o.qx * o.qx + (double)o.qy * o.qy + (double)o.qz * o.qz + (double)o.qw * o.qw);
            if (n > 0)
            {
                o.qx = (float)(o.qx / n); o.qy = (float)(o.qy / n); o.qz = (float)(o.qz / n); o.qw = (float)(o.qw / n);
            }
            return o;
        }

        static bool Finite(float v)
        {
            return !float.IsNaN(v) && !float.IsInfinity(v);
        }

        static bool Valid(PoseMsg p)
        {
            return p != null && p.position != null && p.orientation != null
                && Finite(p.position.x) && Finite(p.position.y) && Finite(p.position.z)
                && Finite(p.orientation.x) && Finite(p.orientation.y) && Finite(p.orientation.z)
                && Finite(p.orientation.w)
                && (p.orientation.x != 0 || p.orientation.y != 0 || p.orientation.z != 0 || p.orientation.w != 0);
        }

        /// Null if the message can be applied, else why not. JsonUtility never throws on missing
        /// keys (they stay null or 0), so a message is checked before any bone moves.
        public static string Problem(ArmatureMsg msg)
        {
            if (msg == null) return "not an armature message";
            if (msg.header == null || msg.header.stamp == null) return "no header";
            if (msg.name == null || msg.poses == null || msg.name.Length == 0) return "no bones";
            if (msg.name.Length != msg.poses.Length)
                return "name has " + msg.name.Length + " entries but poses " + msg.poses.Length;
            for (int i = 0; i < msg.poses.Length; i++)
            {
                if (string.IsNullOrEmpty(msg.name[i])) return "bone " + i + " has no name";
                if (!Valid(msg.poses[i])) return "pose of " + msg.name[i] + " is incomplete or not finite";
            }
            return null;
        }

        /// Null if the rig message can be used, else why not.
        public static string Problem(RigMsg rig)
        {
            if (rig == null || rig.name == null || rig.parent == null || rig.rest == null) return "incomplete rig";
            if (rig.name.Length == 0 || rig.parent.Length != rig.name.Length || rig.rest.Length != rig.name.Length)
                return "rig name, parent and rest differ in length";
            if (rig.pose_space != "parent") return "rig poses are not parent-relative: " + rig.pose_space;
            if (rig.mesh == null || string.IsNullOrEmpty(rig.mesh.path)) return "rig without a mesh reference";
            for (int i = 0; i < rig.parent.Length; i++)
            {
                if (rig.parent[i] < -1 || rig.parent[i] >= rig.name.Length || rig.parent[i] == i)
                    return "bad parent index of " + rig.name[i];
                if (!Valid(rig.rest[i])) return "rest pose of " + rig.name[i] + " is incomplete or not finite";
            }
            return null;
        }

        /// For each wire name the index of the bone of that name in `boneNames` (-1 if the scene's
        /// rig has none). The map is rebuilt only when the wire names change.
        public static int[] MapBones(string[] wireNames, IList<string> boneNames)
        {
            var byName = new Dictionary<string, int>();
            for (int i = 0; i < boneNames.Count; i++)
            {
                if (boneNames[i] != null && !byName.ContainsKey(boneNames[i])) byName[boneNames[i]] = i;
            }
            int[] map = new int[wireNames.Length];
            for (int i = 0; i < wireNames.Length; i++)
            {
                int j;
                map[i] = wireNames[i] != null && byName.TryGetValue(wireNames[i], out j) ? j : -1;
            }
            return map;
        }

        public static bool SameNames(string[] a, string[] b)
        {
            if (a == null || b == null || a.Length != b.Length) return false;
            for (int i = 0; i < a.Length; i++)
            {
                if (a[i] != b[i]) return false;
            }
            return true;
        }
    }
}
